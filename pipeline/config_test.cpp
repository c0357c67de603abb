#include "pipeline/config.hpp"

#include <gtest/gtest.h>

#include <fstream>

#include "tests/testing.hpp"

namespace {

struct InnerConfig {
  int iterations = 10;        // ICP iterations
  double scale = 0.5;         // kernel scale [m]
  template <class V>
  void visit(V& v) {
    v("iterations", iterations, "ICP iterations");
    v("scale", scale, "kernel scale [m]");
  }
};

struct TestConfig {
  double range_m = 100.0;               // max range [m]
  bool enabled = true;                  // switch
  std::string mode = "auto";            // mode
  std::vector<double> angles = {1, 2};  // angles [deg]
  InnerConfig inner;                    // nested
  template <class V>
  void visit(V& v) {
    v("range_m", range_m, "max range [m]");
    v("enabled", enabled, "switch");
    v.choice("mode", mode, {"auto", "imu", "off"}, "mode");
    v("angles", angles, "angles [deg]");
    v.section("inner", inner, "nested");
  }
};

std::filesystem::path write(const gs::testing::TempDir& dir, const std::string& text) {
  const auto path = dir / "config.yaml";
  std::ofstream(path) << text;
  return path;
}

TEST(Config, DefaultsWhenNoFile) {
  const auto c = gs::config::load<TestConfig>({}, "odometry");
  EXPECT_EQ(c.range_m, 100.0);
  EXPECT_EQ(c.inner.iterations, 10);
}

TEST(Config, FileOverridesOnlyItsSection) {
  gs::testing::TempDir dir;
  const auto file = write(dir, "odometry:\n  range_m: 50\n  inner:\n    iterations: 3\n"
                               "deskew:\n  whatever: 1\n");
  const auto c = gs::config::load<TestConfig>({file, {}}, "odometry");
  EXPECT_EQ(c.range_m, 50.0);
  EXPECT_EQ(c.inner.iterations, 3);
  EXPECT_EQ(c.inner.scale, 0.5);
}

TEST(Config, UnknownKeyIsAnErrorWithItsFullPath) {
  gs::testing::TempDir dir;
  const auto file = write(dir, "odometry:\n  inner:\n    iteratons: 3\n");
  try {
    gs::config::load<TestConfig>({file, {}}, "odometry");
    FAIL() << "no error";
  } catch (const gs::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("odometry.inner.iteratons"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(file.string()), std::string::npos) << e.what();
  }
}

TEST(Config, UnknownSectionIsAnError) {
  gs::testing::TempDir dir;
  const auto file = write(dir, "odometri:\n  range_m: 3\n");
  EXPECT_THROW(gs::config::load<TestConfig>({file, {}}, "odometry"), gs::ConfigError);
}

TEST(Config, WrongTypeIsAnError) {
  gs::testing::TempDir dir;
  for (const char* text : {"odometry:\n  range_m: far\n", "odometry:\n  inner:\n    iterations: 2.5\n",
                           "odometry:\n  enabled: maybe\n", "odometry:\n  angles: 3\n",
                           "odometry:\n  inner: 4\n", "odometry:\n  mode: fast\n"}) {
    const auto file = write(dir, text);
    EXPECT_THROW(gs::config::load<TestConfig>({file, {}}, "odometry"), gs::ConfigError) << text;
  }
}

TEST(Config, SetOverridesAreTypedAndChecked) {
  auto c = gs::config::load<TestConfig>({{}, {"odometry.range_m=25", "inner.scale=0.1", "mode=imu"}},
                                        "odometry");
  EXPECT_EQ(c.range_m, 25.0);
  EXPECT_EQ(c.inner.scale, 0.1);
  EXPECT_EQ(c.mode, "imu");
  EXPECT_THROW(gs::config::load<TestConfig>({{}, {"range_m=abc"}}, "odometry"), gs::ConfigError);
  EXPECT_THROW(gs::config::load<TestConfig>({{}, {"inner.nope=1"}}, "odometry"), gs::ConfigError);
  EXPECT_THROW(gs::config::load<TestConfig>({{}, {"range_m"}}, "odometry"), gs::ConfigError);
}

TEST(Config, YamlRoundTripsExactly) {
  TestConfig c;
  c.range_m = 0.1 + 0.2;  // not representable in few digits
  c.mode = "off";
  c.inner.iterations = 7;
  gs::testing::TempDir dir;
  const auto file = write(dir, gs::config::to_yaml(c, "odometry"));
  const auto back = gs::config::load<TestConfig>({file, {}}, "odometry");
  EXPECT_EQ(back.range_m, c.range_m);
  EXPECT_EQ(back.mode, "off");
  EXPECT_EQ(back.inner.iterations, 7);
  EXPECT_EQ(gs::config::to_json(back), gs::config::to_json(c));
}

TEST(Config, FormatDoubleIsShortAndExact) {
  EXPECT_EQ(gs::config::format_double(0.5), "0.5");
  EXPECT_EQ(gs::config::format_double(2.0), "2.0");
  EXPECT_EQ(std::stod(gs::config::format_double(0.1 + 0.2)), 0.1 + 0.2);
}

}  // namespace
