#include "pipeline/files.hpp"

#include <gtest/gtest.h>

#include "pipeline/errors.hpp"
#include "pipeline/qa.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;

TEST(Files, AtomicWriteLeavesNoTemporary) {
  gs::testing::TempDir dir;
  gs::write_file_atomic(dir / "a" / "out.txt", "hello");
  EXPECT_EQ(gs::read_file(dir / "a" / "out.txt"), "hello");
  for (const auto& e : fs::directory_iterator(dir / "a")) EXPECT_EQ(e.path().filename(), "out.txt");
}

TEST(Files, UncommittedFileLeavesNothing) {
  gs::testing::TempDir dir;
  {
    gs::AtomicFile f(dir / "out.bin");
    std::ofstream(f.tmp_path()) << "partial";
    EXPECT_TRUE(fs::exists(f.tmp_path()));
  }  // a failure before commit
  EXPECT_TRUE(fs::is_empty(dir.path()));
}

TEST(Files, HashIsStableAndContentSensitive) {
  gs::testing::TempDir dir;
  gs::write_file_atomic(dir / "a", "abc");
  gs::write_file_atomic(dir / "b", "abd");
  EXPECT_EQ(gs::hash_file(dir / "a"), gs::hash_bytes("abc", 3));
  EXPECT_NE(gs::hash_file(dir / "a"), gs::hash_file(dir / "b"));
  EXPECT_EQ(gs::hash_file(dir / "a").size(), 16u);
}

TEST(Files, UnreadableFileIsAnInputErrorNamingIt) {
  gs::testing::TempDir dir;
  try {
    gs::read_file(dir / "missing.txt");
    FAIL();
  } catch (const gs::InputError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.txt"), std::string::npos);
  }
  EXPECT_THROW(gs::hash_file(dir / "missing.txt"), gs::InputError);
}

TEST(Qa, RecordsInputsAndValidatesAgainstSchema) {
  gs::testing::TempDir dir;
  gs::write_file_atomic(dir / "in" / "x.txt", "12345");
  gs::write_file_atomic(dir / "in" / "sub" / "y.txt", "678");
  gs::Qa qa("odometry");
  qa.input(dir / "in" / "x.txt", "trajectory");
  qa.input(dir / "in", "session");
  qa.count("scans", 2);
  qa.warn("something to look at");
  qa.quality()["rms_m"] = 0.01;
  const auto& doc = qa.doc();
  EXPECT_EQ(doc["inputs"][0]["bytes"], 5);
  EXPECT_EQ(doc["inputs"][1]["files"], 2);
  EXPECT_EQ(doc["inputs"][1]["bytes"], 8);
  // What the runtime adds before writing.
  nlohmann::json full = doc;
  full["status"] = "ok";
  full["started_at"] = "2026-01-01T00:00:00Z";
  full["version_groundslam"] = "0.1.0";
  full["config"] = nlohmann::json::object();
  full["config_file"] = "";
  full["threads"] = 2;
  full["timing"] = {{"wall_s", 1.0}, {"cpu_s", 1.5}};
  full["peak_rss_mib"] = gs::peak_rss_mib();
  EXPECT_EQ(gs::testing::schema_errors(full, "qa.schema.json"), "");
  full.erase("timing");
  EXPECT_NE(gs::testing::schema_errors(full, "qa.schema.json"), "");
}
