// The Ceres factors of the pose graph (pose_graph.hpp): the SE(3) manifold,
// the cost functions of its residuals, and the whitening they share. Internal:
// included only by pose_graph_factors.cpp (the residuals in plain Eigen and the
// factors' checks) and pose_graph_solve.cpp (the solve). Ceres is included
// here and in those two files only.
#pragma once

#include <ceres/ceres.h>
#include <ceres/rotation.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>

#include "pipeline/plane.hpp"
#include "pipeline/pose_graph.hpp"
#include "pipeline/pose_graph_block.hpp"

namespace gs::pose_graph::internal {

// The 4×3 matrix M with q ⊗ [δ; 0] = M δ (quaternion product, x y z w order):
// the columns are orthonormal for a unit q.
inline Eigen::Matrix<double, 4, 3> quaternion_product_matrix(const double* q) {
  const double x = q[0], y = q[1], z = q[2], w = q[3];
  Eigen::Matrix<double, 4, 3> M;
  M << w, -z, y,   //
      z, w, -x,    //
      -y, x, w,    //
      -x, -y, -z;
  return M;
}

// ---------------------------------------------------------------------------
// SE(3) manifold with the project's right perturbation (DESIGN.md, "Tangent
// spaces"): x ⊞ ξ = x · Exp(ξ), ξ = [ω, v], Exp of pipeline/geometry.hpp.
//
// With x = (t, q) and Exp(ξ) = (V(ω) v, q(ω)):
//   x ⊞ ξ = (t + R V(ω) v, q ⊗ q(ω)),   q(ω) = [sin(|ω|/2) ω/|ω|, cos(|ω|/2)].
// At ξ = 0, V(ω) v = v + O(|ω||v|) and q(ω) = [ω/2, 1] + O(|ω|²), so
//   P = ∂(x ⊞ ξ)/∂ξ |₀ = [ 0     R ]   (rows t; columns ω, v)
//                        [ ½M    0 ]   (rows q)
// with M of quaternion_product_matrix. Its left inverse, used as the Minus
// Jacobian and to lift the tangent-space Jacobians of the analytic factors to
// the ambient space (J_ambient = J_ξ P⁺, so that Ceres' J_ambient P = J_ξ):
//   P⁺ = [ 0    2Mᵀ ]   (rows ω)
//        [ Rᵀ   0   ]   (rows v),   P⁺ P = I₆ since MᵀM = I₃, RᵀR = I₃.
class Se3Manifold final : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 7; }
  int TangentSize() const override { return 6; }

  bool Plus(const double* x, const double* delta, double* x_plus_delta) const override {
    const Vector6d xi = Eigen::Map<const Vector6d>(delta);
    const PoseBlock out = to_block(from_block(x) * se3_exp(xi));
    std::copy(out.begin(), out.end(), x_plus_delta);
    return true;
  }

  bool PlusJacobian(const double* x, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 7, 6, Eigen::RowMajor>> P(jacobian);
    P.setZero();
    P.block<3, 3>(0, 3) = from_block(x).linear();
    P.block<4, 3>(3, 0) = 0.5 * quaternion_product_matrix(x + 3);
    return true;
  }

  bool Minus(const double* y, const double* x, double* y_minus_x) const override {
    const Vector6d xi = se3_log(from_block(x).inverse() * from_block(y));
    Eigen::Map<Vector6d> out(y_minus_x);
    out = xi;
    return true;
  }

  bool MinusJacobian(const double* x, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> Pp(jacobian);
    Pp = plus_jacobian_left_inverse(x);
    return true;
  }

  static Eigen::Matrix<double, 6, 7> plus_jacobian_left_inverse(const double* x) {
    Eigen::Matrix<double, 6, 7> Pp = Eigen::Matrix<double, 6, 7>::Zero();
    Pp.block<3, 4>(0, 3) = 2.0 * quaternion_product_matrix(x + 3).transpose();
    Pp.block<3, 3>(3, 0) = from_block(x).linear().transpose();
    return Pp;
  }
};

// Upper-triangular S with SᵀS = Σ⁻¹ (whitening: ‖S r‖² = rᵀ Σ⁻¹ r).
template <int N>
Eigen::Matrix<double, N, N> sqrt_information(const Eigen::Matrix<double, N, N>& cov) {
  const Eigen::Matrix<double, N, N> info = cov.inverse();
  const Eigen::Matrix<double, N, N> sym = 0.5 * (info + info.transpose());
  Eigen::LLT<Eigen::Matrix<double, N, N>> llt(sym);
  assert(llt.info() == Eigen::Success);
  return llt.matrixU();
}

// ---------------------------------------------------------------------------
// Relative-pose factor (odometry and loop edges), after Ceres'
// examples/slam/pose_graph_3d, in the project's tangent space.
//
// Measurement: T̃_ab = T_from_to with T_ab = T̃_ab · Exp(ξ), ξ ~ N(0, Σ) (the
// right perturbation of keyframe-export's covariance). The estimate of the
// same transform is T̂_ab = T_wa⁻¹ T_wb, so the residual is the perturbation
// that explains it:
//   E = T̃_ab⁻¹ T_wa⁻¹ T_wb,     r = Log(E) = [ω, v],   rᵀ Σ⁻¹ r → eq. (18).
// In terms of quaternions and translations:
//   q_ab = q_a* ⊗ q_b,  t_ab = R_aᵀ (t_b − t_a),
//   q_E = q̃* ⊗ q_ab,   t_E = R̃ᵀ (t_ab − t̃),
//   ω = angle-axis of q_E,   v = V(ω)⁻¹ t_E,
//   V⁻¹ = I − ½[ω]× + c [ω]×²,   c = (1 − (θ/2) cot(θ/2)) / θ²  (→ 1/12 + θ²/720 as θ → 0).
// So r equals gs::se3_log(E) exactly (checked in the tests). The whitened
// residual is S r with SᵀS = Σ⁻¹. Jacobians by automatic differentiation.
struct RelativePoseFactor {
  RelativePoseFactor(const Eigen::Isometry3d& T_from_to, const Matrix6d& cov)
      : q_inv(Eigen::Quaterniond(T_from_to.linear()).conjugate()),
        t(T_from_to.translation()),
        S(sqrt_information<6>(cov)) {}

  template <class T>
  bool operator()(const T* a, const T* b, T* residual) const {
    Eigen::Quaternion<T> q_ab;
    Eigen::Matrix<T, 3, 1> t_ab;
    relative(a, b, &q_ab, &t_ab);
    const Eigen::Quaternion<T> q_m_inv = q_inv.template cast<T>();
    return whitened(q_m_inv * q_ab, q_m_inv * (t_ab - t.template cast<T>()), residual);
  }

  // T_wa⁻¹ T_wb of two pose blocks [t, q_xyzw].
  template <class T>
  static void relative(const T* a, const T* b, Eigen::Quaternion<T>* q_ab, Eigen::Matrix<T, 3, 1>* t_ab) {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const Eigen::Map<const Vec3> t_a(a), t_b(b);
    const Eigen::Quaternion<T> q_a_inv = Eigen::Quaternion<T>(a[6], a[3], a[4], a[5]).conjugate();
    *q_ab = q_a_inv * Eigen::Quaternion<T>(b[6], b[3], b[4], b[5]);
    *t_ab = q_a_inv * (t_b - t_a);
  }

  // S Log(E) for E = (q_e, t_e).
  template <class T>
  bool whitened(const Eigen::Quaternion<T>& q_e, const Eigen::Matrix<T, 3, 1>& t_e, T* residual) const {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const T quat[4] = {q_e.w(), q_e.x(), q_e.y(), q_e.z()};
    T omega_raw[3];
    ceres::QuaternionToAngleAxis(quat, omega_raw);
    const Vec3 omega(omega_raw[0], omega_raw[1], omega_raw[2]);
    const T theta2 = omega.squaredNorm();
    T c;
    if (theta2 < T(1e-8)) {
      c = T(1.0 / 12.0) + theta2 / T(720.0);
    } else {
      using std::cos;
      using std::sin;
      using std::sqrt;
      const T half = sqrt(theta2) / T(2.0);
      c = (T(1.0) - half * cos(half) / sin(half)) / theta2;
    }
    const Vec3 wt = omega.cross(t_e);
    const Vec3 v = t_e - T(0.5) * wt + c * omega.cross(wt);

    Eigen::Matrix<T, 6, 1> r;
    r << omega, v;
    Eigen::Map<Eigen::Matrix<T, 6, 1>> out(residual);
    out = S.template cast<T>() * r;
    return true;
  }

  static ceres::CostFunction* create(const RelativeEdge& edge) {
    return new ceres::AutoDiffCostFunction<RelativePoseFactor, 6, 7, 7>(
        new RelativePoseFactor(edge.T_from_to, edge.cov));
  }

  Eigen::Quaterniond q_inv;
  Eigen::Vector3d t;
  Matrix6d S;
};

// The odometry edge with the odometry's tilt-rate bias (beyond the paper):
// the ICP's rotation errs systematically, by a constant roll and pitch rate
// b = (b_x, b_y, 0) per metre of travel (campus: −0.011° of pitch per 1.2 m
// key-frame edge). With B = Exp([b L, 0]) for an edge of length L the
// measurement without the bias is T̃_ab B⁻¹, T_ab = T̃_ab B⁻¹ Exp(ξ), so
//   E = B T̃_ab⁻¹ T_wa⁻¹ T_wb,   r = Log(E) as above.
// Yaw's rate is left out: nothing in the graph but loops references yaw.
struct BiasedRelativePoseFactor {
  BiasedRelativePoseFactor(const RelativeEdge& edge)
      : base(edge.T_from_to, edge.cov), length_m(edge.T_from_to.translation().norm()) {}

  template <class T>
  bool operator()(const T* a, const T* b, const T* bias, T* residual) const {
    Eigen::Quaternion<T> q_ab;
    Eigen::Matrix<T, 3, 1> t_ab;
    RelativePoseFactor::relative(a, b, &q_ab, &t_ab);
    const T aa[3] = {bias[0] * T(length_m), bias[1] * T(length_m), T(0)};
    T qb[4];
    ceres::AngleAxisToQuaternion(aa, qb);
    const Eigen::Quaternion<T> q_bias(qb[0], qb[1], qb[2], qb[3]);
    const Eigen::Quaternion<T> q_m_inv = q_bias * base.q_inv.template cast<T>();
    return base.whitened(q_m_inv * q_ab, q_bias * (base.q_inv.template cast<T>() * (t_ab - base.t.template cast<T>())),
                         residual);
  }

  static ceres::CostFunction* create(const RelativeEdge& edge) {
    return new ceres::AutoDiffCostFunction<BiasedRelativePoseFactor, 6, 7, 7, 2>(new BiasedRelativePoseFactor(edge));
  }

  RelativePoseFactor base;
  double length_m;
};

// Zero-mean prior on the tilt-rate bias, r = b / σ.
struct BiasPriorFactor {
  explicit BiasPriorFactor(double sigma) : inv_sigma(1.0 / sigma) {}
  template <class T>
  bool operator()(const T* bias, T* residual) const {
    residual[0] = bias[0] * T(inv_sigma);
    residual[1] = bias[1] * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(double sigma) {
    return new ceres::AutoDiffCostFunction<BiasPriorFactor, 2, 2>(new BiasPriorFactor(sigma));
  }
  double inv_sigma;
};

// The edge with the bias taken out of its measurement: T̃ Exp(−[b L, 0]),
// the transform BiasedRelativePoseFactor compares the estimate with.
inline RelativeEdge unbiased(const RelativeEdge& e, const Eigen::Vector2d& bias_rad_per_m) {
  RelativeEdge out = e;
  const double L = e.T_from_to.translation().norm();
  const Vector6d b = (Vector6d() << bias_rad_per_m * L, 0.0, 0.0, 0.0, 0.0).finished();
  out.T_from_to = e.T_from_to * se3_exp(-b);
  return out;
}

// ---------------------------------------------------------------------------
// Tilt prior (beyond the paper): r = (R_w_kᵀ up_w − up_k) / σ. For small
// errors r ≈ (up_k × δθ) / σ, perpendicular to up_k: roll and pitch only.
struct TiltFactor {
  TiltFactor(const TiltObservation& o) : up_world(o.up_world), up_kf(o.up_kf), inv_sigma(1.0 / o.sigma_rad) {}

  template <class T>
  bool operator()(const T* x, T* residual) const {
    const Eigen::Quaternion<T> q(x[6], x[3], x[4], x[5]);
    const Eigen::Matrix<T, 3, 1> up = q.conjugate() * up_world.template cast<T>();
    for (int i = 0; i < 3; ++i) residual[i] = (up[i] - T(up_kf[i])) * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(const TiltObservation& o) {
    return new ceres::AutoDiffCostFunction<TiltFactor, 3, 7>(new TiltFactor(o));
  }
  Eigen::Vector3d up_world, up_kf;
  double inv_sigma;
};

// Height factor (beyond the paper; SolverOptions::plane_residual "distance"):
// only the distance of the key-frame's LiDAR origin from the landmark plane,
// r = (s (d − n·t_w_j) − ‖Π^j‖) / σ_d, with Π^w = d n, s = ±1 the side of the
// plane the key-frame is on at the initial estimate, σ_d² = n_jᵀ Σ_Π^j n_j.
// It depends neither on the key-frame's rotation nor on the observed normal,
// so a biased normal cannot tilt or turn the key-frame through the lever arm
// ‖t_w_j‖ of eq. (19)'s world form; the tilt then comes from the tilt priors.
struct HeightFactor {
  HeightFactor(double distance_m, double side, double sigma_m)
      : distance_m(distance_m), side(side), inv_sigma(1.0 / sigma_m) {}

  template <class T>
  bool operator()(const T* cp, const T* x, T* residual) const {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const Vec3 pi = Eigen::Map<const Vec3>(cp);
    const T d = pi.norm();
    const Vec3 n = pi / d;
    const Vec3 t(x[0], x[1], x[2]);
    residual[0] = (T(side) * (d - n.dot(t)) - T(distance_m)) * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(double distance_m, double side, double sigma_m) {
    return new ceres::AutoDiffCostFunction<HeightFactor, 1, 3, 7>(new HeightFactor(distance_m, side, sigma_m));
  }
  double distance_m, side, inv_sigma;
};

// The weak normal prior of a height-factor landmark: r = (Π/‖Π‖ − n0) / σ.
struct NormalPriorFactor {
  NormalPriorFactor(const Eigen::Vector3d& n0, double sigma_rad) : n0(n0), inv_sigma(1.0 / sigma_rad) {}

  template <class T>
  bool operator()(const T* cp, T* residual) const {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const Vec3 n = Eigen::Map<const Vec3>(cp).normalized();
    for (int i = 0; i < 3; ++i) residual[i] = (n[i] - T(n0[i])) * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(const Eigen::Vector3d& n0, double sigma_rad) {
    return new ceres::AutoDiffCostFunction<NormalPriorFactor, 3, 3>(new NormalPriorFactor(n0, sigma_rad));
  }
  Eigen::Vector3d n0;
  double inv_sigma;
};

// Normal factor (with HeightFactor, SolverOptions::distance_normals): the
// observed normal n_j (key-frame frame) turned into the world against the
// landmark's, r = (s Π/‖Π‖ − R_w_j n_j) / σ_n, s the key-frame's side of the
// plane, σ_n² = ½ tr(P Σ_Π^j P) / ‖Π^j‖², P the projector onto the plane.
// The normal part of eq. (19)'s information without its world-form lever
// arm: a biased normal turns the key-frame by its angle, not by that angle
// times ‖t_w_j‖.
struct NormalFactor {
  NormalFactor(const Eigen::Vector3d& n_kf, double side, double sigma_rad)
      : n_kf(n_kf), side(side), inv_sigma(1.0 / sigma_rad) {}

  template <class T>
  bool operator()(const T* cp, const T* x, T* residual) const {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const Vec3 n = Eigen::Map<const Vec3>(cp).normalized() * T(side);
    const Eigen::Quaternion<T> q(x[6], x[3], x[4], x[5]);
    const Vec3 m = q * n_kf.template cast<T>();
    for (int i = 0; i < 3; ++i) residual[i] = (n[i] - m[i]) * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(const PlaneObservation& o, double side) {
    const Eigen::Vector3d n_j = o.cp_kf.normalized();
    const Eigen::Matrix3d P = Eigen::Matrix3d::Identity() - n_j * n_j.transpose();
    const double sigma_rad = std::sqrt(0.5 * (P * o.cov * P).trace()) / o.cp_kf.norm();
    return new ceres::AutoDiffCostFunction<NormalFactor, 3, 3, 7>(new NormalFactor(n_j, side, sigma_rad));
  }
  Eigen::Vector3d n_kf;
  double side, inv_sigma;
};

// Parallel floors (beyond the paper): the unit normals of two floor
// landmarks in the world form, r = (Π_a/‖Π_a‖ − s Π_b/‖Π_b‖) / σ, s = ±1 so
// that a floor above the world origin (CP pointing up) compares with one
// below it (CP pointing down).
struct ParallelFactor {
  ParallelFactor(double sign, double sigma_rad) : sign(sign), inv_sigma(1.0 / sigma_rad) {}

  template <class T>
  bool operator()(const T* a, const T* b, T* residual) const {
    using Vec3 = Eigen::Matrix<T, 3, 1>;
    const Vec3 na = Eigen::Map<const Vec3>(a).normalized(), nb = Eigen::Map<const Vec3>(b).normalized();
    for (int i = 0; i < 3; ++i) residual[i] = (na[i] - T(sign) * nb[i]) * T(inv_sigma);
    return true;
  }
  static ceres::CostFunction* create(double sign, double sigma_rad) {
    return new ceres::AutoDiffCostFunction<ParallelFactor, 3, 3, 3>(new ParallelFactor(sign, sigma_rad));
  }
  double sign, inv_sigma;
};

// ---------------------------------------------------------------------------
// SE3-plane factor: eq. (19) with the landmark anchored in key-frame a.
//
// Key-frame j (pose T_wj) observes the plane as Π^j, HF [n^j, d^j] (eq. 4).
// Eq. (19) expresses that observation in the landmark's frame and compares it
// with the landmark; with the world frame of (19) replaced by the anchor's
// frame a (T_aj = T_wa⁻¹ T_wj):
//   n^a = R_aj n^j,   d^a = d^j + (n^a)ᵀ t_aj                      eqs. (3)–(4)
//   r = Π^a − d^j R_aj n^j − (R_aj n^j)ᵀ t_aj (R_aj n^j)         eq. (19)
//     = Π^a − transform_cp(Π^j, T_aj⁻¹)      (pipeline/plane.hpp)
// Jacobians (exact; pipeline/plane.hpp, anchored_plane_residual_jacobians):
//   ∂r/∂Π^a = I                                                  eq. (20)
//   ∂r/∂ξ_j = [(d^a [n^a]× + n^a t_ajᵀ [n^a]×) R_aj,  −n^a (n^a)ᵀ R_aj]
//            (eqs. (21)–(22) are this with the terms in t dropped and the
//             perturbation taken on the left, in the world frame)
//   ∂r/∂ξ_a = −∂r/∂ξ_j · Ad(T_aj⁻¹)   (T_wa Exp(ξ_a) moves frame a)
// lifted to Ceres' ambient 7-vectors by J_ambient = J_ξ P⁺ (Se3Manifold).
//
// Information: the residual's uncertainty comes from the observation Π^j,
// so Σ_r = J_o Σ_Π^j J_oᵀ with J_o = ∂r/∂Π^j (eq. 17 with the sign of r;
// DESIGN.md: propagate Σ_Π^j through ∂r/∂Π^j), evaluated at the graph's
// initial estimate, held fixed during one Ceres solve and recomputed at the
// current estimate between solves (SolverOptions::plane_covariance_updates).
// Whitened: S r, SᵀS = Σ_r⁻¹.
//
// When j is the anchor itself the residual is r = Π^a − Π^a_observed; it
// has no pose block (PlaneAtAnchorFactor).
// The whitening S of a plane factor, replaceable between solves (Σ_r is
// recomputed at the current estimate, SolverOptions::plane_covariance_updates).
class WhitenedPlaneFactor {
 public:
  explicit WhitenedPlaneFactor(const Eigen::Matrix3d& cov_r) : S_(sqrt_information<3>(cov_r)) {}
  virtual ~WhitenedPlaneFactor() = default;
  void set_covariance(const Eigen::Matrix3d& cov_r) { S_ = sqrt_information<3>(cov_r); }

 protected:
  Eigen::Matrix3d S_;
};

class PlaneFactor final : public ceres::SizedCostFunction<3, 3, 7, 7>, public WhitenedPlaneFactor {
 public:
  PlaneFactor(const Eigen::Vector3d& cp_j, const Eigen::Matrix3d& cov_r)
      : WhitenedPlaneFactor(cov_r), cp_j_(cp_j) {}

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const Eigen::Map<const Eigen::Vector3d> cp_a(parameters[0]);
    const Eigen::Isometry3d T_wa = from_block(parameters[1]);
    const Eigen::Isometry3d T_wj = from_block(parameters[2]);
    Eigen::Map<Eigen::Vector3d> r(residuals);
    r = S_ * anchored_plane_residual(cp_a, T_wa, T_wj, cp_j_);
    if (!jacobians) return true;
    const AnchoredResidualJacobians J = anchored_plane_residual_jacobians(cp_a, T_wa, T_wj, cp_j_);
    if (jacobians[0]) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> J0(jacobians[0]);
      J0 = S_ * J.J_landmark;
    }
    if (jacobians[1]) {
      Eigen::Map<Eigen::Matrix<double, 3, 7, Eigen::RowMajor>> J1(jacobians[1]);
      J1 = S_ * J.J_anchor_pose * Se3Manifold::plus_jacobian_left_inverse(parameters[1]);
    }
    if (jacobians[2]) {
      Eigen::Map<Eigen::Matrix<double, 3, 7, Eigen::RowMajor>> J2(jacobians[2]);
      J2 = S_ * J.J_pose * Se3Manifold::plus_jacobian_left_inverse(parameters[2]);
    }
    return true;
  }

 private:
  Eigen::Vector3d cp_j_;
};

class PlaneAtAnchorFactor final : public ceres::SizedCostFunction<3, 3>, public WhitenedPlaneFactor {
 public:
  PlaneAtAnchorFactor(const Eigen::Vector3d& cp_a_observed, const Eigen::Matrix3d& cov_r)
      : WhitenedPlaneFactor(cov_r), cp_obs_(cp_a_observed) {}

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const Eigen::Map<const Eigen::Vector3d> cp_a(parameters[0]);
    Eigen::Map<Eigen::Vector3d> r(residuals);
    r = S_ * (cp_a - cp_obs_);
    if (jacobians && jacobians[0]) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> J0(jacobians[0]);
      J0 = S_;
    }
    return true;
  }

 private:
  Eigen::Vector3d cp_obs_;
};

// SE3-plane factor in the world frame: eq. (19) exactly as the paper writes it.
//
// The landmark is its world CP Π^w (a free 3-vector); key-frame j (pose T_wj)
// observes it as Π^j, HF [n^j, d^j]:
//   n^w = R_wj n^j,   d^w = d^j + (n^w)ᵀ t_wj                        eqs. (3)–(4)
//   r = Π^w − d^j R_wj n^j − (R_wj n^j)ᵀ t_wj (R_wj n^j)             eq. (19)
//     = Π^w − transform_cp(Π^j, T_wj⁻¹)     (gs::plane_residual)
// Jacobians (exact; gs::plane_residual_jacobians):
//   ∂r/∂Π^w = I                                                      eq. (20)
//   ∂r/∂ω_j = (d^w [n^w]× + n^w t_wjᵀ [n^w]×) R_wj
//            (eq. 21, J_R ≈ −d^j (R n^j)^∧, drops the terms in t_wj and
//             perturbs R on the left)
//   ∂r/∂v_j = −n^w (n^w)ᵀ R_wj                                       (eq. 22, right perturbation)
// lifted to Ceres' ambient 7-vector by J_ambient = J_ξ P⁺ (Se3Manifold).
// Information: Σ_r = J_o Σ_Π^j J_oᵀ, J_o = ∂r/∂Π^j = −eq. (17) at T_wj⁻¹
// (DESIGN.md: the information of (19) lives in the world frame); it grows
// with the lever arm ‖t_wj‖ (a tilt σ of Π^j moves Π^w by ~σ‖t‖), and is
// recomputed at the current estimate between solves.
class WorldPlaneFactor final : public ceres::SizedCostFunction<3, 3, 7>, public WhitenedPlaneFactor {
 public:
  WorldPlaneFactor(const Eigen::Vector3d& cp_j, const Eigen::Matrix3d& cov_r)
      : WhitenedPlaneFactor(cov_r), cp_j_(cp_j) {}

  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override {
    const Eigen::Map<const Eigen::Vector3d> cp_w(parameters[0]);
    const Eigen::Isometry3d T_wj = from_block(parameters[1]);
    Eigen::Map<Eigen::Vector3d> r(residuals);
    r = S_ * plane_residual(cp_w, T_wj, cp_j_);
    if (!jacobians) return true;
    const PlaneResidualJacobians J = plane_residual_jacobians(cp_w, T_wj, cp_j_);
    if (jacobians[0]) {
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> J0(jacobians[0]);
      J0 = S_ * J.J_landmark;
    }
    if (jacobians[1]) {
      Eigen::Map<Eigen::Matrix<double, 3, 7, Eigen::RowMajor>> J1(jacobians[1]);
      J1 = S_ * J.J_pose * Se3Manifold::plus_jacobian_left_inverse(parameters[1]);
    }
    return true;
  }

 private:
  Eigen::Vector3d cp_j_;
};

}  // namespace gs::pose_graph::internal
