// Bad inputs the fuzzers and the issue-17 review found, each as a small byte
// string: every one an InputError naming the file, none undefined behaviour
// (the sanitize build runs them under ASan and UBSan).
#include <gtest/gtest.h>

#include <cstring>
#include <fstream>

#include "io/json_artifact.hpp"
#include "io/keyframes.hpp"
#include "io/pcd.hpp"
#include "io/session.hpp"
#include "io/trajectory.hpp"
#include "pipeline/errors.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
namespace io = gs::io;
using gs::testing::TempDir;

namespace {

fs::path write_bytes(const fs::path& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
  return path;
}

// The InputError's message; a failure when nothing or something else is thrown.
template <class F>
std::string input_error(F&& f) {
  try {
    f();
  } catch (const gs::InputError& e) {
    return e.what();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected InputError, got: " << e.what();
    return "";
  }
  ADD_FAILURE() << "expected InputError, nothing was thrown";
  return "";
}

#define EXPECT_INPUT_ERROR(statement, file, fragment)                                \
  do {                                                                               \
    const std::string m_ = input_error([&] { statement; });                          \
    EXPECT_NE(m_.find(fs::path(file).string()), std::string::npos) << m_;            \
    EXPECT_NE(m_.find(fragment), std::string::npos) << m_;                           \
  } while (0)

template <class... T>
std::string raw(T... values) {
  std::string s;
  (s.append(reinterpret_cast<const char*>(&values), sizeof(values)), ...);
  return s;
}

std::string pcd_header(const std::string& points, const std::string& data) {
  return "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH " + points +
         "\nHEIGHT 1\nPOINTS " + points + "\nDATA " + data + "\n";
}

}  // namespace

// ---------------------------------------------------------------------------
// PCD

TEST(PcdRegression, CompressedHeaderAskingForGigabytesIsRefusedBeforeAllocating) {
  // 300,000,000 points of 12 bytes (3.6 GB) "in" a 20-byte LZF block: the
  // reader once resized its buffer to the header's count first.
  TempDir dir;
  const fs::path f = write_bytes(dir / "huge.pcd", pcd_header("300000000", "binary_compressed") +
                                                       raw(uint32_t(20), uint32_t(3600000000u)) +
                                                       std::string(20, '\x1f'));
  EXPECT_LT(fs::file_size(f), 200u);
  EXPECT_INPUT_ERROR(io::read_pcd(f), f, "more than a compressed block of 20 bytes can hold");
}

TEST(PcdRegression, TrailingBytesAfterTheDeclaredPointsAreIgnored) {
  // PCL's writer pads binary data (1,978,274 bytes for 123398 × 16): the
  // declared points are read, the padding ignored (one warning a run).
  TempDir dir;
  const std::string pts = raw(1.f, 2.f, 3.f, 4.f, 5.f, 6.f);
  const fs::path f = write_bytes(dir / "pad.pcd", pcd_header("2", "binary") + pts + std::string(3906, '\0'));
  const gs::PointCloud c = io::read_pcd(f);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.xyz[1], Eigen::Vector3f(4, 5, 6));
  // Fewer bytes than declared stay an error.
  const fs::path s = write_bytes(dir / "short.pcd", pcd_header("3", "binary") + pts);
  EXPECT_INPUT_ERROR(io::read_pcd(s), s, "truncated");
}

TEST(PcdRegression, ZeroPointsInEveryEncodingIsAnEmptyCloud) {
  TempDir dir;
  for (const char* data : {"ascii", "binary"}) {
    const fs::path f = write_bytes(dir / (std::string(data) + ".pcd"), pcd_header("0", data));
    EXPECT_TRUE(io::read_pcd(f).empty()) << data;
  }
  const fs::path c = write_bytes(dir / "c.pcd", pcd_header("0", "binary_compressed") + raw(uint32_t(0), uint32_t(0)));
  EXPECT_TRUE(io::read_pcd(c).empty());
  // A 0-byte block that claims points is a lie, not a division or a null pointer.
  const fs::path l = write_bytes(dir / "l.pcd", pcd_header("5", "binary_compressed") + raw(uint32_t(0), uint32_t(60)));
  EXPECT_INPUT_ERROR(io::read_pcd(l), l, "header lies");
}

// ---------------------------------------------------------------------------
// PLY

TEST(PlyRegression, ElementSizesThatOverflowTheSkipAreAnError) {
  // 2^61 records of 8 bytes before the vertices: the skip once wrapped to a
  // small number and the vertices were read 4 KB before the buffer.
  TempDir dir;
  const fs::path f = write_bytes(
      dir / "wrap.ply",
      "ply\nformat binary_little_endian 1.0\nelement junk 2305843009213693952\nproperty double a\n"
      "element vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n" +
          raw(1.f, 2.f, 3.f));
  EXPECT_INPUT_ERROR(io::read_ply(f), f, "element 'junk'");
}

TEST(PlyRegression, ZeroVerticesIsAnEmptyCloud) {
  TempDir dir;
  const std::string props = "property float x\nproperty float y\nproperty float z\nend_header\n";
  const fs::path b = write_bytes(dir / "b.ply", "ply\nformat binary_little_endian 1.0\nelement vertex 0\n" + props);
  EXPECT_TRUE(io::read_ply(b).empty());
  const fs::path a = write_bytes(dir / "a.ply", "ply\nformat ascii 1.0\nelement vertex 0\n" + props);
  EXPECT_TRUE(io::read_ply(a).empty());
}

// ---------------------------------------------------------------------------
// JSON integers: range-checked before they become an int.

TEST(JsonInt, OutOfRangeFractionalAndNonNumbersAreErrorsNamingTheField) {
  const fs::path f = "floors.json";
  EXPECT_EQ(gs::json_int(nlohmann::json(42), f, "id"), 42);
  EXPECT_EQ(gs::json_int(nlohmann::json(3.0), f, "id"), 3);
  EXPECT_EQ(gs::json_int(nlohmann::json(-7), f, "id"), -7);
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("1e20"), f, "\"id\""), f, "\"id\" is 1e+20");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("3e9"), f, "\"id\""), f, "\"id\"");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("3000000000"), f, "\"id\""), f, "3000000000");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("-3000000000"), f, "\"id\""), f, "-3000000000");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("18446744073709551615"), f, "\"id\""), f, "\"id\"");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json(2.5), f, "\"id\""), f, "2.5");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json("3"), f, "\"id\""), f, "expected an integer");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json::parse("NaN", nullptr, false), f, "\"id\""), f, "\"id\"");
  EXPECT_INPUT_ERROR(gs::json_int(nlohmann::json(-1), f, "\"id\"", 0), f, "0..2147483647");
  const nlohmann::json obj = {{"a", 1}};
  EXPECT_INPUT_ERROR(gs::json_int(obj, "b", f, "floor 0"), f, "floor 0: \"b\" is missing");
  EXPECT_INPUT_ERROR(gs::json_ints(nlohmann::json::parse("[1, 1e20]"), f, "\"landmarks\""), f, "\"landmarks\"[1]");
}

TEST(JsonInt, KeyframeIdOf1e20IsAnInputError) {
  TempDir dir;
  const fs::path f = write_bytes(
      dir / "keyframes.json",
      R"({"schema":"groundslam.keyframes","version":1,"keyframes":[{"id":1e20,"scan":0,"stamp":0,)"
      R"("T_world_kf":[0,0,0,0,0,0,1]}],"edges":[]})");
  EXPECT_INPUT_ERROR(io::read_keyframes(f), f, "\"id\" is 1e+20");
  const fs::path g = write_bytes(
      dir / "edges.json",
      R"({"schema":"groundslam.keyframes","version":1,"keyframes":[],"edges":[{"from":-5e300,"to":0}]})");
  EXPECT_INPUT_ERROR(io::read_keyframes(g), g, "edge 0: \"from\"");
}

TEST(JsonArtifactRegression, ANumberBeyondADoubleIsAnInputError) {
  // Found by fuzz_json (crash-7f9accb5...): nlohmann's parser throws
  // out_of_range, not parse_error, for 1e1110; it escaped as an internal error.
  TempDir dir;
  const fs::path f = write_bytes(
      dir / "edges.json",
      R"({"schema":"groundslam.odometry_edges","version":1,"edges":[{"fr[Ato":1,"T_from_to":[1,0,0,0,0,0,1],)"
      R"("cov":[1e1110,0,0,0,0,0,1e-4,0,}])");
  EXPECT_INPUT_ERROR(io::read_artifact(f, "groundslam.odometry_edges", 1), f, "not valid JSON: ");
  EXPECT_INPUT_ERROR(io::read_artifact(f, "groundslam.odometry_edges", 1), f, "number overflow");
}
