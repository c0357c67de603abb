// groundslam-import --bag BAG | --pcd-dir DIR --out SESSION [...]: a ROS 1
// bag, a ROS 2 bag (rosbag2 folder, .mcap or .db3 file) or a folder of PCD
// files to a native session; --dry-run describes the recording instead,
// writing nothing.
#include <CLI/CLI.hpp>
#include <iostream>

#include "pipeline/errors.hpp"
#include "pipeline/runtime.hpp"
#include "stages/import/import.hpp"

int main(int argc, char** argv) {
  std::string bag, pcd_dir, stamps, out, extrinsics;
  gs::import::BagTopics topics;
  bool dry_run = false, as_json = false, force = false;
  return gs::run_stage<gs::import::ImportConfig>(
      argc, argv,
      {"import", "a ROS 1 or ROS 2 bag or a folder of PCD files to a native session", false, false},
      [&](const gs::import::ImportConfig& config, gs::StageContext&) {
        if (bag.empty() == pcd_dir.empty()) throw gs::ConfigError("give exactly one of --bag BAG and --pcd-dir DIR");
        if (!stamps.empty() && pcd_dir.empty()) throw gs::ConfigError("--stamps goes with --pcd-dir");
        const gs::import::PcdDirOptions pcd{stamps};
        if (dry_run) {
          const auto facts = !bag.empty() ? gs::import::describe_bag(bag, config)
                                          : gs::import::describe_pcd_dir(pcd_dir, pcd, config);
          std::cout << (as_json ? facts.dump(2) + "\n" : gs::import::to_text(facts)) << std::flush;
          return;
        }
        if (out.empty()) throw gs::ConfigError("--out SESSION is required (or --dry-run)");
        const auto summary = !bag.empty()
                                 ? gs::import::import_bag(bag, out, topics, extrinsics, config, force)
                                 : gs::import::import_pcd_dir(pcd_dir, out, pcd, extrinsics, config, force);
        if (as_json) std::cout << summary.dump(2) << "\n";
        else
          std::cout << out << ": " << summary["scans"].get<size_t>() << " scans, "
                    << summary["points"].get<size_t>() << " points ("
                    << summary["nonfinite_dropped"].get<size_t>() << " NaN/Inf dropped)\n";
      },
      [&](CLI::App& app) {
        app.add_option("--bag", bag,
                       "bag to import: a ROS 1 .bag file, a rosbag2 folder (metadata.yaml with .db3 or .mcap "
                       "files), or a single .mcap or .db3 file");
        app.add_option("--pcd-dir", pcd_dir, "folder of .pcd scans to import (in name order, or stamp order with stamps from the names)");
        app.add_option("--stamps", stamps,
                       "with --pcd-dir: one stamp [s or ns] a line, one per file in name order "
                       "(default: stamps from the numeric file names)");
        app.add_option("--out", out, "the native session folder to write (must not exist)");
        app.add_option("--lidar-topic", topics.lidar,
                       "sensor_msgs/PointCloud2 topic (default: the only one in the bag)");
        app.add_option("--imu-topic", topics.imu,
                       "sensor_msgs/Imu topic, or none (default: the only one, if any)");
        app.add_option("--wheel-topic", topics.wheel,
                       "nav_msgs/Odometry or geometry_msgs/TwistStamped topic (forward speed), or none "
                       "(default: the only one, if any)");
        app.add_option("--extrinsics", extrinsics,
                       "YAML with T_base_lidar and T_base_imu as {translation_m, quaternion_xyzw} "
                       "(default: the bag's /tf_static, else identity)");
        app.add_flag("--dry-run", dry_run, "describe the bag or folder (topics, rates, fields, time field); write nothing");
        app.add_flag("--json", as_json, "print the description or the import summary as JSON");
        app.add_flag("--force", force, "replace --out if it exists");
      });
}
