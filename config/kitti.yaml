# Profile for KITTI odometry sequences (HDL-64E, scans already
# motion-compensated, no IMU or wheel data). Overrides config/default.yaml;
# a KITTI-layout session runs with it when no CONFIG is given.
# Sections are added as the stages that read them land.
evaluate:
  match_tolerance_s: 0.02  # KITTI stamps come from times.txt, as the ground truth's
odometry:
  vertical_angle_correction_deg: 0.22  # KITTI's HDL-64E reads its beams slightly low (issue 8; peers' KITTI runs); on kitti-05-head 0 / 0.15 / 0.22 / 0.3 give a worst frame-to-frame rotation error of 0.035 / 0.027 / 0.025 / 0.023 deg
  icp:
    kernel_scale_m: 0.1  # real HDL-64E noise: the default's narrow 0.03 m kernel drops good points (worst frame error 2.1 cm vs 1.7 cm on kitti-05-head)
  sliding_map:
    range_cutoff_m: 80.0  # the paper's KITTI cut-off for the range-based map (ICP-Odom*, maintenance: range)
ground-fit:
  lidar_height_m: 1.73  # KITTI's Velodyne is 1.73 m above the road (the KITTI setup); its calib has no base frame, so the session's T_base_lidar puts it at 0
