// The pose graph and its Ceres solve (pose_graph.hpp). Ceres is included here
// only.
#include "pipeline/pose_graph.hpp"

#include <ceres/ceres.h>
#include <ceres/gradient_checker.h>
#include <ceres/rotation.h>

#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <memory>
#include <stdexcept>

#include "pipeline/errors.hpp"
#include "pipeline/json_int.hpp"
#include "pipeline/plane.hpp"

namespace gs::pose_graph {
namespace {

constexpr double kRadToDeg = 180.0 / 3.14159265358979323846;

// ---------------------------------------------------------------------------
// Parameter blocks. A pose is 7 doubles [tx, ty, tz, qx, qy, qz, qw] (Eigen's
// quaternion memory order after the translation), a landmark 3 doubles Π^a.

using PoseBlock = std::array<double, 7>;

PoseBlock to_block(const Eigen::Isometry3d& T) {
  const Eigen::Quaterniond q(T.linear());
  const Eigen::Vector3d t = T.translation();
  return {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
}

Eigen::Isometry3d from_block(const double* x) {
  const Eigen::Quaterniond q(x[6], x[3], x[4], x[5]);
  return make_pose({x[0], x[1], x[2]}, q.normalized());
}

// The 4×3 matrix M with q ⊗ [δ; 0] = M δ (quaternion product, x y z w order):
// the columns are orthonormal for a unit q.
Eigen::Matrix<double, 4, 3> quaternion_product_matrix(const double* q) {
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

template <int N>
bool positive_definite(const Eigen::Matrix<double, N, N>& m) {
  if (!m.allFinite()) return false;
  Eigen::LLT<Eigen::Matrix<double, N, N>> llt(0.5 * (m + m.transpose()));
  return llt.info() == Eigen::Success;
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
RelativeEdge unbiased(const RelativeEdge& e, const Eigen::Vector2d& bias_rad_per_m) {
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

ceres::LossFunction* make_loss(const std::string& name, double scale) {
  if (name == "none") return nullptr;
  if (name == "huber") return new ceres::HuberLoss(scale);
  if (name == "cauchy") return new ceres::CauchyLoss(scale);
  throw std::invalid_argument("unknown robust loss '" + name + "' (none, huber, cauchy)");
}

// ρ'(s) of the loss at s = ‖S r‖²: the weight the residual ends up with.
double loss_weight(const std::string& name, double scale, double s) {
  if (name == "huber") return s <= scale * scale ? 1.0 : scale / std::sqrt(s);
  if (name == "cauchy") return 1.0 / (1.0 + s / (scale * scale));
  return 1.0;
}

// Which landmarks take the world form (1) and which the anchored one (0) at
// the graph's estimate: the world form unless options say anchor, or the
// landmark's ‖Π^w‖ is below min_world_cp_norm_m (CP's singularity).
std::vector<char> world_form(const Graph& graph, const SolverOptions& options) {
  if (options.landmark_frame != "world" && options.landmark_frame != "anchor")
    throw std::invalid_argument("unknown landmark_frame '" + options.landmark_frame + "' (world, anchor)");
  std::vector<char> out(graph.landmarks.size(), 0);
  if (options.landmark_frame != "world") return out;
  for (size_t l = 0; l < graph.landmarks.size(); ++l) {
    const PlaneLandmark& lm = graph.landmarks[l];
    const Eigen::Vector3d cp_w = transform_cp(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)].inverse());
    out[l] = cp_w.norm() >= options.min_world_cp_norm_m;
  }
  return out;
}

// The landmark's solve parameter: Π^w (world form) or Π^a.
Eigen::Vector3d landmark_parameter(const Graph& graph, size_t l, bool world) {
  const PlaneLandmark& lm = graph.landmarks[l];
  return world ? transform_cp(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)].inverse()) : lm.cp_anchor;
}

// The eq. (19) residual of observation o of landmark l in its form.
Eigen::Vector3d plane_residual_of(const Graph& graph, size_t l, const PlaneObservation& o, bool world) {
  const PlaneLandmark& lm = graph.landmarks[l];
  if (world) return plane_residual(landmark_parameter(graph, l, true), graph.T_world_kf[size_t(o.keyframe)], o.cp_kf);
  return anchored_plane_residual(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)],
                                 graph.T_world_kf[size_t(o.keyframe)], o.cp_kf);
}

// Σ_r of every plane observation at the given graph: [landmark][observation].
std::vector<std::vector<Eigen::Matrix3d>> plane_covariances(const Graph& graph, const std::vector<char>& world) {
  std::vector<std::vector<Eigen::Matrix3d>> out(graph.landmarks.size());
  for (size_t l = 0; l < graph.landmarks.size(); ++l) {
    const PlaneLandmark& lm = graph.landmarks[l];
    for (const PlaneObservation& o : lm.observations)
      out[l].push_back(world[l] ? world_plane_residual_covariance(Eigen::Vector3d::Zero(),
                                                                  graph.T_world_kf[size_t(o.keyframe)], o)
                                : plane_residual_covariance(lm.cp_anchor, graph.T_world_kf[size_t(lm.anchor)],
                                                            graph.T_world_kf[size_t(o.keyframe)], o));
  }
  return out;
}

double median_of(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const size_t mid = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + long(mid), v.end());
  return v[mid];
}

void finish(FactorStats* s, std::vector<double> chi2, double sum_t2, double sum_r2) {
  s->count = int(chi2.size());
  if (chi2.empty()) return;
  for (double c : chi2) {
    s->chi2_sum += c;
    s->chi2_max = std::max(s->chi2_max, c);
  }
  s->chi2_mean = s->chi2_sum / double(chi2.size());
  s->chi2_median = median_of(std::move(chi2));
  s->rms_translation_m = std::sqrt(sum_t2 / double(s->count));
  s->rms_rotation_deg = std::sqrt(sum_r2 / double(s->count)) * kRadToDeg;
}

FactorStats edge_stats(const Graph& graph, const std::vector<RelativeEdge>& edges,
                       std::vector<double>* chi2_out = nullptr) {
  FactorStats s;
  std::vector<double> chi2;
  double sum_t2 = 0.0, sum_r2 = 0.0;
  for (const RelativeEdge& e : edges) {
    const Eigen::Isometry3d& T_wa = graph.T_world_kf[size_t(e.from)];
    const Eigen::Isometry3d& T_wb = graph.T_world_kf[size_t(e.to)];
    const Vector6d r = relative_pose_residual(T_wa, T_wb, e.T_from_to);
    chi2.push_back(r.dot(e.cov.inverse() * r));
    const Eigen::Isometry3d E = e.T_from_to.inverse() * T_wa.inverse() * T_wb;
    sum_t2 += E.translation().squaredNorm();
    sum_r2 += r.head<3>().squaredNorm();
  }
  if (chi2_out) *chi2_out = chi2;
  finish(&s, std::move(chi2), sum_t2, sum_r2);
  return s;
}

// The landmark pairs of the parallel-floor factors: every floor landmark in
// the world form with the first one (the floor of the earliest anchor).
std::vector<std::pair<size_t, size_t>> parallel_pairs(const Graph& graph, const std::vector<char>& world) {
  std::vector<size_t> floors;
  for (size_t l = 0; l < graph.landmarks.size(); ++l)
    if (graph.landmarks[l].floor >= 0 && world[l]) floors.push_back(l);
  std::vector<std::pair<size_t, size_t>> pairs;
  if (floors.empty()) return pairs;
  const size_t first = *std::min_element(floors.begin(), floors.end(), [&](size_t a, size_t b) {
    return graph.landmarks[a].anchor < graph.landmarks[b].anchor;
  });
  for (size_t l : floors)
    if (l != first) pairs.emplace_back(first, l);
  return pairs;
}

GraphStats graph_stats(const Graph& graph, const SolverOptions& options,
                       const std::vector<std::vector<Eigen::Matrix3d>>& plane_cov, const std::vector<char>& world) {
  GraphStats st;
  st.odometry = edge_stats(graph, graph.odometry);
  st.loops = edge_stats(graph, graph.loops);
  if (options.use_planes) {
    std::vector<double> chi2;
    double sum2 = 0.0, max_m = 0.0;
    for (size_t l = 0; l < graph.landmarks.size(); ++l) {
      const PlaneLandmark& lm = graph.landmarks[l];
      for (size_t k = 0; k < lm.observations.size(); ++k) {
        const PlaneObservation& o = lm.observations[k];
        const Eigen::Vector3d r = plane_residual_of(graph, l, o, world[l]);
        chi2.push_back(r.dot(plane_cov[l][k].inverse() * r));
        sum2 += r.squaredNorm();
        max_m = std::max(max_m, r.norm());
      }
    }
    finish(&st.planes, std::move(chi2), 0.0, 0.0);
    if (st.planes.count > 0) st.planes.rms_m = std::sqrt(sum2 / st.planes.count);
    st.planes.max_m = max_m;
  }
  if (options.use_tilts) {
    std::vector<double> chi2;
    double sum_r2 = 0.0;
    for (const TiltObservation& o : graph.tilts) {
      const Eigen::Vector3d r = tilt_residual(graph.T_world_kf[size_t(o.keyframe)], o);
      chi2.push_back(r.squaredNorm() / (o.sigma_rad * o.sigma_rad));
      sum_r2 += r.squaredNorm();
    }
    finish(&st.tilts, std::move(chi2), 0.0, sum_r2);
  }
  if (options.use_planes && options.parallel_floors_sigma_deg > 0) {
    std::vector<double> chi2;
    double sum_r2 = 0.0;
    const double sigma = options.parallel_floors_sigma_deg / kRadToDeg;
    for (const auto& [a, b] : parallel_pairs(graph, world)) {
      const Eigen::Vector3d na = landmark_parameter(graph, a, true).normalized();
      const Eigen::Vector3d nb = landmark_parameter(graph, b, true).normalized();
      const Eigen::Vector3d r = na - (na.dot(nb) < 0 ? -nb : nb);
      chi2.push_back(r.squaredNorm() / (sigma * sigma));
      sum_r2 += r.squaredNorm();
    }
    finish(&st.parallel, std::move(chi2), 0.0, sum_r2);
  }
  st.total_chi2 = st.odometry.chi2_sum + st.loops.chi2_sum + st.planes.chi2_sum + st.tilts.chi2_sum +
                  st.parallel.chi2_sum;
  return st;
}

}  // namespace

// ---------------------------------------------------------------------------

Vector6d relative_pose_residual(const Eigen::Isometry3d& T_world_from, const Eigen::Isometry3d& T_world_to,
                                const Eigen::Isometry3d& T_from_to_measured) {
  return se3_log(T_from_to_measured.inverse() * T_world_from.inverse() * T_world_to);
}

Eigen::Matrix3d plane_residual_covariance(const Eigen::Vector3d& cp_anchor,
                                          const Eigen::Isometry3d& T_world_anchor,
                                          const Eigen::Isometry3d& T_world_kf,
                                          const PlaneObservation& observation) {
  const AnchoredResidualJacobians J =
      anchored_plane_residual_jacobians(cp_anchor, T_world_anchor, T_world_kf, observation.cp_kf);
  const Eigen::Matrix3d cov = J.J_observation * observation.cov * J.J_observation.transpose();
  return 0.5 * (cov + cov.transpose());
}

Eigen::Matrix3d world_plane_residual_covariance(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                                const PlaneObservation& observation) {
  const PlaneResidualJacobians J = plane_residual_jacobians(cp_world, T_world_kf, observation.cp_kf);
  const Eigen::Matrix3d cov = J.J_observation * observation.cov * J.J_observation.transpose();
  return 0.5 * (cov + cov.transpose());
}

Eigen::Vector3d tilt_residual(const Eigen::Isometry3d& T_world_kf, const TiltObservation& o) {
  return T_world_kf.linear().transpose() * o.up_world - o.up_kf;
}

Matrix6d compose_covariance(const Matrix6d& cov_ab, const Eigen::Isometry3d& T_b_c, const Matrix6d& cov_bc) {
  const Matrix6d Ad = se3_adjoint(T_b_c.inverse());
  return Ad * cov_ab * Ad.transpose() + cov_bc;
}

void validate(const Graph& graph) {
  const int n = int(graph.T_world_kf.size());
  auto check_kf = [&](int k, const std::string& what) {
    if (k < 0 || k >= n)
      throw std::invalid_argument(what + " names key-frame " + std::to_string(k) + " of " +
                                  std::to_string(n));
  };
  for (const auto* edges : {&graph.odometry, &graph.loops})
    for (const RelativeEdge& e : *edges) {
      const std::string what = "edge " + std::to_string(e.from) + "->" + std::to_string(e.to);
      check_kf(e.from, what);
      check_kf(e.to, what);
      if (e.from == e.to) throw std::invalid_argument(what + " joins a key-frame to itself");
      if (!positive_definite<6>(e.cov)) throw std::invalid_argument(what + ": covariance not positive definite");
    }
  for (const PlaneLandmark& lm : graph.landmarks) {
    const std::string what = "landmark " + std::to_string(lm.id);
    check_kf(lm.anchor, what + " anchor");
    if (!(lm.cp_anchor.norm() > kMinCpNorm))
      throw std::invalid_argument(what + ": CP at the singularity (|Π| ~ 0) in its anchor frame");
    for (const PlaneObservation& o : lm.observations) {
      check_kf(o.keyframe, what + " observation");
      if (!(o.cp_kf.norm() > kMinCpNorm))
        throw std::invalid_argument(what + ": observation of key-frame " + std::to_string(o.keyframe) +
                                    " at the singularity (|Π| ~ 0)");
      if (!positive_definite<3>(o.cov))
        throw std::invalid_argument(what + ": observation of key-frame " + std::to_string(o.keyframe) +
                                    " has a covariance that is not positive definite");
    }
  }
  for (const TiltObservation& o : graph.tilts) {
    check_kf(o.keyframe, "tilt prior");
    if (!(o.sigma_rad > 0) || std::abs(o.up_kf.norm() - 1) > 1e-6 || std::abs(o.up_world.norm() - 1) > 1e-6)
      throw std::invalid_argument("tilt prior of key-frame " + std::to_string(o.keyframe) +
                                  ": sigma must be > 0 and the up vectors unit");
  }
}

GraphStats evaluate(const Graph& graph, const SolverOptions& options) {
  validate(graph);
  const std::vector<char> world = world_form(graph, options);
  return graph_stats(graph, options, plane_covariances(graph, world), world);
}

SolveResult optimize(const Graph& graph, const SolverOptions& options) {
  validate(graph);
  SolveResult result;
  result.graph = graph;
  result.fixed_keyframe = options.fixed_keyframe;
  result.plane_residual = options.plane_residual;
  result.parallel_floors_sigma_deg = options.parallel_floors_sigma_deg;
  result.distance_normals = options.distance_normals;
  const std::vector<char> world = world_form(graph, options);
  auto plane_cov = plane_covariances(graph, world);  // at the initial estimate (updated between solves)
  result.before = graph_stats(graph, options, plane_cov, world);

  std::vector<PoseBlock> poses;
  poses.reserve(graph.T_world_kf.size());
  for (const Eigen::Isometry3d& T : graph.T_world_kf) poses.push_back(to_block(T));
  // Π^w (world form, from the initial estimate of the anchor, its first observer) or Π^a.
  std::vector<Eigen::Vector3d> cps;
  for (size_t l = 0; l < graph.landmarks.size(); ++l) cps.push_back(landmark_parameter(graph, l, world[l]));

  Se3Manifold manifold;
  ceres::Problem::Options problem_options;
  problem_options.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(problem_options);
  auto pose = [&](int k) {
    double* x = poses[size_t(k)].data();
    if (!problem.HasParameterBlock(x)) problem.AddParameterBlock(x, 7, &manifold);
    return x;
  };

  // The odometry's tilt-rate bias [rad/m], estimated against the tilt priors
  // (without them a bias turning the whole chain led LM from a start with
  // every plane many σ off into a wrong minimum: optimize_test's 3 m drift).
  const bool with_bias = options.tilt_rate_bias_sigma_deg_per_m > 0 && options.use_tilts && !graph.tilts.empty() &&
                         !graph.odometry.empty();
  result.tilt_rate_bias_sigma_deg_per_m = with_bias ? options.tilt_rate_bias_sigma_deg_per_m : 0.0;
  std::array<double, 2> bias = {0.0, 0.0};
  for (const RelativeEdge& e : graph.odometry) {
    if (with_bias)
      problem.AddResidualBlock(BiasedRelativePoseFactor::create(e), nullptr, pose(e.from), pose(e.to), bias.data());
    else
      problem.AddResidualBlock(RelativePoseFactor::create(e), nullptr, pose(e.from), pose(e.to));
  }
  if (with_bias)
    problem.AddResidualBlock(BiasPriorFactor::create(options.tilt_rate_bias_sigma_deg_per_m / kRadToDeg), nullptr,
                             bias.data());
  // Loops under a loss wrapper, so that the annealing below can change its scale.
  std::vector<ceres::LossFunctionWrapper*> loop_losses;
  for (const RelativeEdge& e : graph.loops) {
    ceres::LossFunction* loss = make_loss(options.loop_loss, options.loop_loss_scale);
    if (loss) {
      loop_losses.push_back(new ceres::LossFunctionWrapper(loss, ceres::TAKE_OWNERSHIP));
      loss = loop_losses.back();
    }
    problem.AddResidualBlock(RelativePoseFactor::create(e), loss, pose(e.from), pose(e.to));
  }
  std::vector<std::vector<WhitenedPlaneFactor*>> plane_factors(graph.landmarks.size());
  if (options.use_planes) {
    for (size_t l = 0; l < graph.landmarks.size(); ++l) {
      const PlaneLandmark& lm = graph.landmarks[l];
      (world[l] ? result.world_landmarks : result.anchored_landmarks) += 1;
      for (size_t k = 0; k < lm.observations.size(); ++k) {
        const PlaneObservation& o = lm.observations[k];
        ceres::LossFunction* loss = make_loss(options.plane_loss, options.plane_loss_scale);
        if (world[l] && options.plane_residual == "distance") {
          const Eigen::Vector3d n_j = o.cp_kf.normalized();
          const double d = cps[l].norm();
          const double side = d - cps[l].dot(graph.T_world_kf[size_t(o.keyframe)].translation()) / d >= 0 ? 1.0 : -1.0;
          problem.AddResidualBlock(HeightFactor::create(o.cp_kf.norm(), side, std::sqrt(n_j.dot(o.cov * n_j))), loss,
                                   cps[l].data(), pose(o.keyframe));
          if (options.distance_normals)
            problem.AddResidualBlock(NormalFactor::create(o, side),
                                     make_loss(options.plane_loss, options.plane_loss_scale), cps[l].data(),
                                     pose(o.keyframe));
        } else if (world[l]) {
          auto* f = new WorldPlaneFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data(), pose(o.keyframe));
          plane_factors[l].push_back(f);
        } else if (o.keyframe == lm.anchor) {
          auto* f = new PlaneAtAnchorFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data());
          plane_factors[l].push_back(f);
        } else {
          auto* f = new PlaneFactor(o.cp_kf, plane_cov[l][k]);
          problem.AddResidualBlock(f, loss, cps[l].data(), pose(lm.anchor), pose(o.keyframe));
          plane_factors[l].push_back(f);
        }
        ++result.plane_factors;
      }
    }
  }
  // Height factors alone leave a landmark's normal free about the line of
  // its key-frames (a ramp driven straight, a single observation): without
  // the normal factors a weak prior holds it at the initial estimate (a
  // landmark's own observations, under the levelled poses) there.
  if (options.use_planes && options.plane_residual == "distance" && !options.distance_normals)
    for (size_t l = 0; l < graph.landmarks.size(); ++l)
      if (world[l]) {
        const Eigen::Vector3d n0 = cps[l].normalized();
        problem.AddResidualBlock(NormalPriorFactor::create(n0, options.distance_normal_sigma_deg / kRadToDeg), nullptr,
                                 cps[l].data());
      }
  if (options.use_tilts)
    for (const TiltObservation& o : graph.tilts) {
      problem.AddResidualBlock(TiltFactor::create(o), nullptr, pose(o.keyframe));
      ++result.tilt_factors;
    }
  if (options.use_planes && options.parallel_floors_sigma_deg > 0)
    for (const auto& [a, b] : parallel_pairs(graph, world)) {
      const double sign = cps[a].dot(cps[b]) < 0 ? -1.0 : 1.0;
      problem.AddResidualBlock(ParallelFactor::create(sign, options.parallel_floors_sigma_deg / kRadToDeg), nullptr,
                               cps[a].data(), cps[b].data());
      ++result.parallel_factors;
    }
  // The graph at the current values of the parameter blocks (Π^a stored).
  auto current_graph = [&]() {
    Graph g = graph;
    for (size_t k = 0; k < poses.size(); ++k) g.T_world_kf[k] = from_block(poses[k].data());
    for (size_t l = 0; l < cps.size(); ++l)
      g.landmarks[l].cp_anchor = world[l] ? transform_cp(cps[l], g.T_world_kf[size_t(g.landmarks[l].anchor)]) : cps[l];
    return g;
  };
  // Gauge freedom (the graph is invariant to one global SE(3)): fix one pose.
  if (!poses.empty() && options.fixed_keyframe >= 0 && options.fixed_keyframe < int(poses.size()) &&
      problem.HasParameterBlock(poses[size_t(options.fixed_keyframe)].data()))
    problem.SetParameterBlockConstant(poses[size_t(options.fixed_keyframe)].data());

  if (problem.NumResidualBlocks() > 0) {
    ceres::Solver::Options so;
    so.minimizer_type = ceres::TRUST_REGION;
    so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;  // eq. (18) by LM
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
    so.max_num_iterations = options.max_iterations;
    so.function_tolerance = options.function_tolerance;
    so.gradient_tolerance = options.gradient_tolerance;
    so.parameter_tolerance = options.parameter_tolerance;
    so.num_threads = std::max(1, options.threads);
    so.logging_type = ceres::SILENT;
    so.minimizer_progress_to_stdout = false;
    // Graduated non-convexity on the loops' robust loss: from the odometry's
    // estimate a true loop can be many σ off (the drift it corrects), and a
    // loss at its final scale would reject it along with the wrong ones. So
    // the loss starts wide (the worst loop within its quadratic zone, i.e.
    // plain least squares), then narrows by loop_loss_annealing_factor each
    // solve down to loop_loss_scale: the loops that agree with the rest pull
    // the graph together, the one that disagrees ends far out on the loss.
    std::vector<double> scales;
    if (!loop_losses.empty() && options.loop_loss_annealing) {
      std::vector<double> chi2;
      edge_stats(graph, graph.loops, &chi2);
      const double worst = *std::max_element(chi2.begin(), chi2.end());
      for (double c = std::sqrt(worst); c > options.loop_loss_scale && scales.size() < 12;
           c /= options.loop_loss_annealing_factor)
        scales.push_back(c);
    }
    scales.push_back(options.loop_loss_scale);
    // Σ_r recomputed at the current estimate between solves; the last
    // plane_covariance_updates solves are at the final loop scale.
    if (result.plane_factors > 0)
      for (int u = 0; u < options.plane_covariance_updates; ++u) scales.push_back(options.loop_loss_scale);
    for (size_t round = 0; round < scales.size(); ++round) {
      if (round > 0 && result.plane_factors > 0 && options.plane_covariance_updates > 0) {
        plane_cov = plane_covariances(current_graph(), world);
        for (size_t l = 0; l < plane_factors.size(); ++l)
          for (size_t k = 0; k < plane_factors[l].size(); ++k) plane_factors[l][k]->set_covariance(plane_cov[l][k]);
      }
      for (ceres::LossFunctionWrapper* w : loop_losses)
        w->Reset(make_loss(options.loop_loss, scales[round]), ceres::TAKE_OWNERSHIP);
      ceres::Solver::Summary summary;
      ceres::Solve(so, &problem, &summary);
      if (round == 0) result.cost_initial = summary.initial_cost;
      result.termination = summary.BriefReport();
      result.converged = summary.termination_type == ceres::CONVERGENCE;
      result.usable = summary.IsSolutionUsable();
      result.iterations += summary.num_successful_steps + summary.num_unsuccessful_steps;
      result.cost_final = summary.final_cost;
      if (!result.usable) break;
    }
    result.solves = int(scales.size());
  } else {
    result.termination = "nothing to optimize (no residuals)";
    result.converged = result.usable = true;
  }

  if (result.usable) {
    result.graph = current_graph();
    const Eigen::Vector2d b(bias[0], bias[1]);
    result.tilt_rate_bias_deg_per_m = b * kRadToDeg;
    for (RelativeEdge& e : result.graph.odometry) e = unbiased(e, b);
  }
  result.after = graph_stats(result.graph, options, plane_cov, world);
  edge_stats(result.graph, result.graph.loops, &result.loop_chi2);
  for (double c : result.loop_chi2) result.loop_weight.push_back(loss_weight(options.loop_loss, options.loop_loss_scale, c));
  return result;
}

// ---------------------------------------------------------------------------
// Checks.

namespace {
JacobianCheck run_checker(const ceres::CostFunction& f, const std::vector<const ceres::Manifold*>& manifolds,
                          const std::vector<const double*>& params) {
  ceres::NumericDiffOptions nd;
  nd.relative_step_size = 1e-7;
  ceres::GradientChecker checker(&f, &manifolds, nd);
  ceres::GradientChecker::ProbeResults results;
  JacobianCheck out;
  const bool probe_ok = checker.Probe(params.data(), 1e-5, &results);
  out.max_relative_error = results.maximum_relative_error;
  double scale = 1.0;
  for (size_t b = 0; b < results.local_jacobians.size(); ++b) {
    out.max_abs_error = std::max(
        out.max_abs_error, (results.local_jacobians[b] - results.local_numeric_jacobians[b]).cwiseAbs().maxCoeff());
    scale = std::max(scale, results.local_jacobians[b].cwiseAbs().maxCoeff());
  }
  // GradientChecker's relative test fails on entries that are zero up to
  // round-off (1e-15 against 1e-13); judge by the error relative to the
  // Jacobian's largest entry instead.
  out.ok = results.return_value && out.max_abs_error <= 1e-6 * scale;
  if (!probe_ok) out.message = results.error_log;
  return out;
}

// The factor's residual r against the closed form it should equal.
void compare_residual(const Eigen::VectorXd& r, const Eigen::VectorXd& expected, const std::string& what,
                      JacobianCheck* out) {
  const double error = (r - expected).cwiseAbs().maxCoeff();
  out->max_abs_error = std::max(out->max_abs_error, error);
  if (error > 1e-9 * std::max(1.0, expected.cwiseAbs().maxCoeff())) {
    out->ok = false;
    out->message += "residual differs from " + what + " by " + std::to_string(error);
  }
}
}  // namespace

JacobianCheck check_plane_factor(const Eigen::Vector3d& cp_anchor, const Eigen::Isometry3d& T_world_anchor,
                                 const Eigen::Isometry3d& T_world_kf, const PlaneObservation& observation) {
  const Eigen::Matrix3d cov = plane_residual_covariance(cp_anchor, T_world_anchor, T_world_kf, observation);
  PlaneFactor f(observation.cp_kf, cov);
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_anchor), j = to_block(T_world_kf);
  return run_checker(f, {nullptr, &manifold, &manifold}, {cp_anchor.data(), a.data(), j.data()});
}

JacobianCheck check_world_plane_factor(const Eigen::Vector3d& cp_world, const Eigen::Isometry3d& T_world_kf,
                                       const PlaneObservation& observation) {
  const Eigen::Matrix3d cov = world_plane_residual_covariance(cp_world, T_world_kf, observation);
  WorldPlaneFactor f(observation.cp_kf, cov);
  Se3Manifold manifold;
  const PoseBlock j = to_block(T_world_kf);
  return run_checker(f, {nullptr, &manifold}, {cp_world.data(), j.data()});
}

JacobianCheck check_relative_pose_factor(const Eigen::Isometry3d& T_world_from, const Eigen::Isometry3d& T_world_to,
                                         const RelativeEdge& edge) {
  std::unique_ptr<ceres::CostFunction> f(RelativePoseFactor::create(edge));
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_from), b = to_block(T_world_to);
  JacobianCheck out = run_checker(*f, {&manifold, &manifold}, {a.data(), b.data()});
  // The factor's residual is S · Log(E) exactly (gs::se3_log).
  const double* params[2] = {a.data(), b.data()};
  Vector6d r;
  f->Evaluate(params, r.data(), nullptr);
  const Vector6d expected = sqrt_information<6>(edge.cov) * relative_pose_residual(T_world_from, T_world_to, edge.T_from_to);
  compare_residual(r, expected, "S Log(E)", &out);
  return out;
}

JacobianCheck check_biased_relative_pose_factor(const Eigen::Isometry3d& T_world_from,
                                                const Eigen::Isometry3d& T_world_to, const RelativeEdge& edge,
                                                const Eigen::Vector2d& bias_rad_per_m) {
  std::unique_ptr<ceres::CostFunction> f(BiasedRelativePoseFactor::create(edge));
  Se3Manifold manifold;
  const PoseBlock a = to_block(T_world_from), b = to_block(T_world_to);
  std::array<double, 2> bias = {bias_rad_per_m.x(), bias_rad_per_m.y()};
  JacobianCheck out = run_checker(*f, {&manifold, &manifold, nullptr}, {a.data(), b.data(), bias.data()});
  const double* params[3] = {a.data(), b.data(), bias.data()};
  Vector6d r;
  f->Evaluate(params, r.data(), nullptr);
  const Vector6d expected = sqrt_information<6>(edge.cov) *
                            relative_pose_residual(T_world_from, T_world_to, unbiased(edge, bias_rad_per_m).T_from_to);
  compare_residual(r, expected, "S Log((T B^-1)^-1 T_a^-1 T_b)", &out);
  return out;
}

JacobianCheck check_tilt_factor(const Eigen::Isometry3d& T_world_kf, const TiltObservation& observation) {
  std::unique_ptr<ceres::CostFunction> f(TiltFactor::create(observation));
  Se3Manifold manifold;
  const PoseBlock x = to_block(T_world_kf);
  JacobianCheck out = run_checker(*f, {&manifold}, {x.data()});
  const double* params[1] = {x.data()};
  Eigen::Vector3d r;
  f->Evaluate(params, r.data(), nullptr);
  const Eigen::Vector3d expected = tilt_residual(T_world_kf, observation) / observation.sigma_rad;
  compare_residual(r, expected, "tilt_residual / sigma", &out);
  return out;
}

double check_se3_manifold(const Eigen::Isometry3d& T, const Vector6d& delta) {
  Se3Manifold m;
  const PoseBlock x = to_block(T);
  double err = 0.0;
  // Plus against se3_exp, Minus as its inverse.
  PoseBlock y;
  m.Plus(x.data(), delta.data(), y.data());
  const Eigen::Isometry3d Ty = from_block(y.data()), Te = T * se3_exp(delta);
  err = std::max(err, (Ty.matrix() - Te.matrix()).cwiseAbs().maxCoeff());
  Vector6d back;
  m.Minus(y.data(), x.data(), back.data());
  err = std::max(err, (back - delta).cwiseAbs().maxCoeff());
  // PlusJacobian by central differences, and MinusJacobian · PlusJacobian = I.
  Eigen::Matrix<double, 7, 6, Eigen::RowMajor> P;
  m.PlusJacobian(x.data(), P.data());
  const double h = 1e-6;
  for (int c = 0; c < 6; ++c) {
    Vector6d dp = Vector6d::Zero(), dm = Vector6d::Zero();
    dp[c] = h;
    dm[c] = -h;
    PoseBlock yp, ym;
    m.Plus(x.data(), dp.data(), yp.data());
    m.Plus(x.data(), dm.data(), ym.data());
    // Same quaternion hemisphere as x (to_block may flip the sign of q).
    for (PoseBlock* yy : {&yp, &ym}) {
      double dot = 0;
      for (int i = 3; i < 7; ++i) dot += (*yy)[size_t(i)] * x[size_t(i)];
      if (dot < 0)
        for (int i = 3; i < 7; ++i) (*yy)[size_t(i)] = -(*yy)[size_t(i)];
    }
    for (int r = 0; r < 7; ++r)
      err = std::max(err, std::abs((yp[size_t(r)] - ym[size_t(r)]) / (2 * h) - P(r, c)));
  }
  Eigen::Matrix<double, 6, 7, Eigen::RowMajor> Pm;
  m.MinusJacobian(x.data(), Pm.data());
  err = std::max(err, (Pm * P - Matrix6d::Identity()).cwiseAbs().maxCoeff());
  return err;
}

// ---------------------------------------------------------------------------

std::vector<Eigen::Isometry3d> carry_to_scans(const std::vector<Eigen::Isometry3d>& T_world_scan_odometry,
                                              const std::vector<int>& keyframe_scans,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_odometry,
                                              const std::vector<Eigen::Isometry3d>& T_world_kf_optimized) {
  assert(keyframe_scans.size() == T_world_kf_odometry.size());
  assert(keyframe_scans.size() == T_world_kf_optimized.size());
  std::vector<Eigen::Isometry3d> out;
  out.reserve(T_world_scan_odometry.size());
  if (keyframe_scans.empty()) return T_world_scan_odometry;
  size_t k = 0;
  for (size_t s = 0; s < T_world_scan_odometry.size(); ++s) {
    while (k + 1 < keyframe_scans.size() && keyframe_scans[k + 1] <= int(s)) ++k;
    const Eigen::Isometry3d correction = T_world_kf_optimized[k] * T_world_kf_odometry[k].inverse();
    Eigen::Isometry3d T = correction * T_world_scan_odometry[s];
    T.linear() = Eigen::Quaterniond(T.linear()).normalized().toRotationMatrix();
    out.push_back(T);
  }
  return out;
}

// ---------------------------------------------------------------------------
// JSON.

nlohmann::json pose_json(const Eigen::Isometry3d& T) {
  const PoseBlock b = to_block(T);
  return nlohmann::json::array({b[0], b[1], b[2], b[3], b[4], b[5], b[6]});
}

namespace {
template <int R, int C>
nlohmann::json mat_json(const Eigen::Matrix<double, R, C>& m) {
  nlohmann::json a = nlohmann::json::array();
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) a.push_back(m(r, c));
  return a;
}

template <int R, int C>
Eigen::Matrix<double, R, C> mat_from(const nlohmann::json& j, const std::filesystem::path& file,
                                     const std::string& where) {
  if (!j.is_array() || j.size() != size_t(R * C))
    throw InputError(file, where + ": expected " + std::to_string(R * C) + " numbers");
  Eigen::Matrix<double, R, C> m;
  for (int r = 0; r < R; ++r)
    for (int c = 0; c < C; ++c) m(r, c) = j.at(size_t(r * C + c)).get<double>();
  return m;
}

Eigen::Isometry3d pose_from(const nlohmann::json& j, const std::filesystem::path& file, const std::string& where) {
  const Eigen::Matrix<double, 7, 1> v = mat_from<7, 1>(j, file, where);
  const Eigen::Quaterniond q(v[6], v[3], v[4], v[5]);
  if (!(std::abs(q.norm() - 1.0) < 1e-3)) throw InputError(file, where + ": quaternion is not unit");
  return make_pose(v.head<3>(), q.normalized());
}

nlohmann::json edges_json(const std::vector<RelativeEdge>& edges) {
  nlohmann::json a = nlohmann::json::array();
  for (const RelativeEdge& e : edges)
    a.push_back({{"from", e.from}, {"to", e.to}, {"T_from_to", pose_json(e.T_from_to)}, {"cov", mat_json<6, 6>(e.cov)}});
  return a;
}

std::vector<RelativeEdge> edges_from(const nlohmann::json& a, const std::filesystem::path& file,
                                     const std::string& kind) {
  std::vector<RelativeEdge> out;
  for (const auto& e : a) {
    RelativeEdge edge;
    edge.from = json_int(e, "from", file, kind + " edge " + std::to_string(out.size()));
    edge.to = json_int(e, "to", file, kind + " edge " + std::to_string(out.size()));
    const std::string where = kind + " edge " + std::to_string(edge.from) + "->" + std::to_string(edge.to);
    edge.T_from_to = pose_from(e.at("T_from_to"), file, where);
    edge.cov = mat_from<6, 6>(e.at("cov"), file, where + " cov");
    out.push_back(edge);
  }
  return out;
}
}  // namespace

nlohmann::json landmarks_world_json(const Graph& graph) {
  const auto vec = [](const Eigen::Vector3d& v) { return nlohmann::json::array({v.x(), v.y(), v.z()}); };
  nlohmann::json out = nlohmann::json::array();
  for (const PlaneLandmark& lm : graph.landmarks) {
    const Eigen::Isometry3d& T_w_a = graph.T_world_kf[size_t(lm.anchor)];
    const HessePlane h = hesse_from_cp(lm.cp_anchor);
    Eigen::Vector3d n_w = T_w_a.linear() * h.n;
    double d_w = h.d + n_w.dot(T_w_a.translation());  // eq. (3), into the world
    if (n_w.z() < 0) n_w = -n_w, d_w = -d_w;
    out.push_back({{"id", lm.id},
                   {"anchor_keyframe", lm.anchor},
                   {"floor", lm.floor >= 0 ? nlohmann::json(lm.floor) : nlohmann::json()},
                   {"cp_anchor", vec(lm.cp_anchor)},
                   {"cp_world", vec(d_w * n_w)},
                   {"normal_world", vec(n_w)},
                   {"offset_m", d_w},
                   {"observations", lm.observations.size()}});
  }
  return out;
}

nlohmann::json graph_to_json(const Graph& graph) {
  nlohmann::json j;
  j["keyframes"] = nlohmann::json::array();
  for (const Eigen::Isometry3d& T : graph.T_world_kf) j["keyframes"].push_back(pose_json(T));
  j["odometry"] = edges_json(graph.odometry);
  j["loops"] = edges_json(graph.loops);
  j["landmarks"] = nlohmann::json::array();
  for (const PlaneLandmark& lm : graph.landmarks) {
    nlohmann::json obs = nlohmann::json::array();
    for (const PlaneObservation& o : lm.observations)
      obs.push_back({{"keyframe", o.keyframe}, {"cp_kf", mat_json<3, 1>(o.cp_kf)}, {"cov", mat_json<3, 3>(o.cov)}});
    j["landmarks"].push_back({{"id", lm.id},
                              {"anchor", lm.anchor},
                              {"floor", lm.floor},
                              {"cp_anchor", mat_json<3, 1>(lm.cp_anchor)},
                              {"observations", obs}});
  }
  j["tilts"] = nlohmann::json::array();
  for (const TiltObservation& o : graph.tilts)
    j["tilts"].push_back({{"keyframe", o.keyframe},
                          {"up_kf", mat_json<3, 1>(o.up_kf)},
                          {"up_world", mat_json<3, 1>(o.up_world)},
                          {"sigma_deg", o.sigma_rad * kRadToDeg}});
  return j;
}

Graph graph_from_json(const nlohmann::json& j, const std::filesystem::path& file) {
  Graph g;
  try {
    for (const auto& p : j.at("keyframes"))
      g.T_world_kf.push_back(pose_from(p, file, "graph key-frame " + std::to_string(g.T_world_kf.size())));
    g.odometry = edges_from(j.at("odometry"), file, "odometry");
    g.loops = edges_from(j.at("loops"), file, "loop");
    for (const auto& l : j.at("landmarks")) {
      PlaneLandmark lm;
      lm.id = json_int(l, "id", file, "landmark " + std::to_string(g.landmarks.size()));
      const std::string where = "landmark " + std::to_string(lm.id);
      lm.anchor = json_int(l, "anchor", file, where);
      lm.floor = json_int(l, "floor", file, where);
      lm.cp_anchor = mat_from<3, 1>(l.at("cp_anchor"), file, where + " cp_anchor");
      for (const auto& o : l.at("observations")) {
        PlaneObservation ob;
        ob.keyframe = json_int(o, "keyframe", file, where);
        ob.cp_kf = mat_from<3, 1>(o.at("cp_kf"), file, where + " cp_kf");
        ob.cov = mat_from<3, 3>(o.at("cov"), file, where + " cov");
        lm.observations.push_back(ob);
      }
      g.landmarks.push_back(lm);
    }
    if (j.contains("tilts"))
      for (const auto& t : j.at("tilts")) {
        TiltObservation o;
        o.keyframe = json_int(t, "keyframe", file, "tilt prior");
        o.up_kf = mat_from<3, 1>(t.at("up_kf"), file, "tilt prior up_kf");
        o.up_world = mat_from<3, 1>(t.at("up_world"), file, "tilt prior up_world");
        o.sigma_rad = t.at("sigma_deg").get<double>() / kRadToDeg;
        g.tilts.push_back(o);
      }
  } catch (const nlohmann::json::exception& e) {
    throw InputError(file, std::string("malformed pose graph: ") + e.what());
  }
  try {
    validate(g);
  } catch (const std::invalid_argument& e) {
    throw InputError(file, std::string("inconsistent pose graph: ") + e.what());
  }
  return g;
}

nlohmann::json stats_to_json(const GraphStats& stats) {
  auto one = [](const FactorStats& s, bool pose) {
    nlohmann::json j = {{"count", s.count},           {"chi2_sum", s.chi2_sum}, {"chi2_mean", s.chi2_mean},
                        {"chi2_median", s.chi2_median}, {"chi2_max", s.chi2_max}};
    if (pose) {
      j["rms_translation_m"] = s.rms_translation_m;
      j["rms_rotation_deg"] = s.rms_rotation_deg;
    } else {
      j["rms_m"] = s.rms_m;
      j["max_m"] = s.max_m;
    }
    return j;
  };
  return {{"odometry", one(stats.odometry, true)},
          {"loops", one(stats.loops, true)},
          {"planes", one(stats.planes, false)},
          {"tilts", one(stats.tilts, true)},
          {"parallel_floors", one(stats.parallel, true)},
          {"total_chi2", stats.total_chi2}};
}

}  // namespace gs::pose_graph
