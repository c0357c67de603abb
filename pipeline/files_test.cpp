#include "pipeline/files.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <fstream>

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

TEST(Files, StaleTemporariesOfDeadProcessesAreRemovedLiveOnesKept) {
  gs::testing::TempDir dir;
  // A pid that is no process: past the kernel's pid_max (at most 2^22).
  const std::string dead = std::to_string((1 << 22) + 17);
  const std::string alive = std::to_string(::getppid());
  gs::write_file_atomic(dir / "map.pcd", "done");
  std::ofstream(dir / ("map.pcd.tmp." + dead)) << "partial";
  fs::create_directories(dir / "sub");
  std::ofstream(dir / "sub" / ("kf_000001.pcd.tmp." + dead)) << "partial";
  std::ofstream(dir / ("qa.json.tmp." + alive)) << "a concurrent run";
  std::ofstream(dir / "notes.tmp.txt") << "not ours";
  EXPECT_EQ(gs::remove_stale_temporaries(dir.path()), 2u);
  EXPECT_FALSE(fs::exists(dir / ("map.pcd.tmp." + dead)));
  EXPECT_FALSE(fs::exists(dir / "sub" / ("kf_000001.pcd.tmp." + dead)));
  EXPECT_TRUE(fs::exists(dir / ("qa.json.tmp." + alive)));
  EXPECT_TRUE(fs::exists(dir / "notes.tmp.txt"));
  EXPECT_TRUE(fs::exists(dir / "map.pcd"));
}

TEST(Files, AFolderThatCannotBeCreatedIsAnInputErrorWithTheSystemsReason) {
  gs::testing::TempDir dir;
  gs::write_file_atomic(dir / "file", "x");
  try {
    gs::write_file_atomic(dir / "file" / "out.txt", "hello");  // a file where a folder should be
    FAIL() << "no error";
  } catch (const gs::InputError& e) {
    EXPECT_NE(std::string(e.what()).find((dir / "file").string()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("cannot create the folder: "), std::string::npos) << e.what();
  }
}

TEST(Files, AFolderWithoutWritePermissionIsAnInputErrorSayingSo) {
  if (::geteuid() == 0) GTEST_SKIP() << "running as root, which may write any folder: permission test skipped";
  gs::testing::TempDir dir;
  fs::create_directories(dir / "ro");
  fs::permissions(dir / "ro", fs::perms::owner_read | fs::perms::owner_exec);
  try {
    gs::write_file_atomic(dir / "ro" / "out.txt", "hello");
    ADD_FAILURE() << "no error";
  } catch (const gs::InputError& e) {
    EXPECT_NE(std::string(e.what()).find((dir / "ro").string()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("Permission denied"), std::string::npos) << e.what();
  }
  fs::permissions(dir / "ro", fs::perms::owner_all);
}
