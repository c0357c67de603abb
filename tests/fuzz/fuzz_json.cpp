// libFuzzer target: the JSON artifacts' readers. The first byte picks the
// reader; the rest is the file. Seeds carry the matching first byte.
#include "io/keyframes.hpp"
#include "pipeline/pose_graph.hpp"
#include "stages/associate/associate.hpp"
#include "stages/keyframe-export/keyframe_export.hpp"
#include "stages/optimize/optimize.hpp"
#include "tests/fuzz/fuzz_input.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const auto file = gs::fuzz::write_input(data + 1, size - 1, "artifact.json");
  return gs::fuzz::run([&] {
    switch (data[0] % 7) {
      case 0: gs::io::read_keyframes(file); break;
      case 1: gs::optimize::read_floors(file); break;
      case 2: gs::optimize::read_planes(file); break;
      case 3: gs::optimize::read_landmarks(file); break;
      case 4: gs::associate::read_planes(file); break;
      case 5: gs::keyframe_export::read_odometry_edges(file); break;
      case 6: {
        // loop-close reads optimize's graph this way.
        const nlohmann::json doc = gs::io::read_artifact(file, "groundslam.keyframes_optimized", 1);
        try {
          gs::pose_graph::graph_from_json(doc.at("graph"), file);
        } catch (const nlohmann::json::exception&) {  // loop-close turns it into an InputError
        }
        break;
      }
    }
  });
}
