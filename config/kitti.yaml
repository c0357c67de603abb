# Profile for KITTI odometry sequences (HDL-64E, scans already
# motion-compensated, no IMU or wheel data). Overrides config/default.yaml;
# a KITTI-layout session runs with it when no CONFIG is given.
# Sections are added as the stages that read them land.
evaluate:
  match_tolerance_s: 0.02  # KITTI stamps come from times.txt, as the ground truth's
