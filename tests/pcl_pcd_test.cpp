// io::read_pcd against the files PCL's own writer produces (PCL is what
// the public datasets' PCDs come from): ascii, binary, binary_compressed,
// organised clouds with NaNs, `_` padding fields, packed `rgb` floats. PCL
// only in this translation unit (its headers are slow to compile).
#include <gtest/gtest.h>
#include <pcl/PCLPointCloud2.h>
#include <pcl/conversions.h>
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include <cmath>
#include <cstring>
#include <fstream>

#include "io/pcd.hpp"
#include "tests/testing.hpp"

namespace fs = std::filesystem;
using gs::testing::TempDir;

namespace {

pcl::PointCloud<pcl::PointXYZI> xyzi_cloud(int n) {
  pcl::PointCloud<pcl::PointXYZI> c;
  for (int k = 0; k < n; ++k) {
    pcl::PointXYZI p;
    p.x = 0.25f * float(k);
    p.y = -1.5f + 0.01f * float(k);
    p.z = std::sin(0.1f * float(k));
    p.intensity = float(k % 100);
    c.push_back(p);
  }
  return c;
}

// The header line starting with `key`.
std::string header_line(const fs::path& f, const std::string& key) {
  std::ifstream in(f);
  std::string line;
  while (std::getline(in, line))
    if (line.rfind(key, 0) == 0) return line;
  return "";
}

enum class Writer { ascii, binary, compressed };

template <class Cloud>
void save(const fs::path& f, const Cloud& c, Writer w) {
  pcl::PCDWriter writer;
  int rc = 0;
  if (w == Writer::ascii) rc = writer.writeASCII(f.string(), c, 8);
  if (w == Writer::binary) rc = writer.writeBinary(f.string(), c);
  if (w == Writer::compressed) rc = writer.writeBinaryCompressed(f.string(), c);
  ASSERT_EQ(rc, 0) << f;
}

const Writer kWriters[] = {Writer::ascii, Writer::binary, Writer::compressed};
const char* kNames[] = {"ascii", "binary", "binary_compressed"};

}  // namespace

TEST(PclPcd, PointsAndIntensityReadBackFromEveryEncoding) {
  TempDir dir;
  const auto c = xyzi_cloud(1000);
  for (int w = 0; w < 3; ++w) {
    const fs::path f = dir / (std::string(kNames[w]) + ".pcd");
    save(f, c, kWriters[w]);
    const gs::PointCloud g = gs::io::read_pcd(f);
    ASSERT_EQ(g.size(), c.size()) << kNames[w];
    ASSERT_EQ(g.intensity.size(), c.size()) << kNames[w];
    for (size_t k = 0; k < c.size(); ++k) {
      // ascii at 8 digits reads back to the float's nearest value.
      EXPECT_NEAR(g.xyz[k].x(), c[k].x, 1e-6f) << kNames[w] << " point " << k;
      EXPECT_NEAR(g.xyz[k].y(), c[k].y, 1e-6f);
      EXPECT_NEAR(g.xyz[k].z(), c[k].z, 1e-6f);
      EXPECT_EQ(g.intensity[k], c[k].intensity);
    }
  }
}

TEST(PclPcd, OrganisedCloudWithNanPointsDropsAndCountsThem) {
  TempDir dir;
  pcl::PointCloud<pcl::PointXYZ> c(32, 4);  // width 32 (columns), height 4 (beams)
  size_t nans = 0;
  for (size_t k = 0; k < c.size(); ++k) {
    const bool miss = k % 5 == 0;  // a beam with no return
    const float v = miss ? std::numeric_limits<float>::quiet_NaN() : float(k);
    c[k].x = v;
    c[k].y = miss ? v : 1.f;
    c[k].z = miss ? v : 2.f;
    nans += miss;
  }
  c.is_dense = false;
  for (int w = 0; w < 3; ++w) {
    const fs::path f = dir / (std::string("organised_") + kNames[w] + ".pcd");
    save(f, c, kWriters[w]);
    gs::io::CloudReadStats stats;
    const gs::PointCloud g = gs::io::read_pcd(f, &stats);
    EXPECT_EQ(stats.points_in_file, c.size()) << kNames[w];
    EXPECT_EQ(stats.nonfinite_dropped, nans) << kNames[w];
    ASSERT_EQ(g.size(), c.size() - nans) << kNames[w];
    EXPECT_EQ(g.xyz[0], Eigen::Vector3f(1, 1, 2));
  }
}

TEST(PclPcd, PackedRgbAndPaddingFieldsAreReadOrSkipped) {
  // PointXYZRGB has padding after z and after rgb (a 32-byte record); PCL's
  // binary writers name it `_` in the header.
  TempDir dir;
  pcl::PointCloud<pcl::PointXYZRGB> rgb;
  for (int k = 0; k < 200; ++k) {
    // Alpha 255 and red >= 128 make the float's bits a NaN: kept bit for bit.
    pcl::PointXYZRGB p(uint8_t(k), uint8_t(2 * k), uint8_t(255 - k));
    p.x = float(k);
    p.y = 2.f;
    p.z = -3.f;
    rgb.push_back(p);
  }
  pcl::PCLPointCloud2 blob;
  pcl::toPCLPointCloud2(rgb, blob);
  for (int w = 0; w < 3; ++w) {
    const fs::path f = dir / (std::string("rgb_") + kNames[w] + ".pcd");
    pcl::PCDWriter writer;
    const int rc = w == 0 ? writer.writeASCII(f.string(), blob)
                   : w == 1 ? writer.writeBinary(f.string(), blob)
                            : writer.writeBinaryCompressed(f.string(), blob);
    ASSERT_EQ(rc, 0);
    // PCL's binary writer names the padding `_` (FIELDS x y z _ rgb _).
    if (w == 1) {
      EXPECT_EQ(header_line(f, "FIELDS"), "FIELDS x y z _ rgb _");
    }
    const gs::PointCloud g = gs::io::read_pcd(f);
    ASSERT_EQ(g.size(), rgb.size()) << kNames[w];
    const std::vector<float>* packed = nullptr;
    for (const auto& [name, values] : g.extra) {
      EXPECT_NE(name, "_") << kNames[w];
      if (name == "rgb") packed = &values;
    }
    ASSERT_NE(packed, nullptr) << kNames[w] << ": no rgb column";
    for (size_t k = 0; k < rgb.size(); ++k) {
      EXPECT_EQ(g.xyz[k], Eigen::Vector3f(float(k), 2.f, -3.f)) << kNames[w];
      uint32_t bits;
      std::memcpy(&bits, &(*packed)[k], 4);
      EXPECT_EQ(bits, rgb[k].rgba) << kNames[w] << " point " << k;
    }
  }
}

TEST(PclPcd, PclReadsWhatWeWriteAndWeReadPclsPaddedBinary) {
  // PCL's generic (PCLPointCloud2) binary writer pads the file after the
  // data, as in the public KITTI-raw PCDs; the declared points are read.
  TempDir dir;
  const auto c = xyzi_cloud(123);
  pcl::PCLPointCloud2 blob;
  pcl::toPCLPointCloud2(c, blob);
  ASSERT_EQ(pcl::PCDWriter().writeBinary((dir / "pcl.pcd").string(), blob), 0);
  EXPECT_EQ(gs::io::read_pcd(dir / "pcl.pcd").size(), c.size());
  const std::string text = [&] {
    std::ifstream in(dir / "pcl.pcd", std::ios::binary);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  }();
  EXPECT_EQ(header_line(dir / "pcl.pcd", "COUNT"), "COUNT 1 1 1 4 1 12");  // x y z _ intensity _: 32 bytes
  const size_t data = text.find("DATA binary\n") + 12;
  EXPECT_GT(text.size(), data + c.size() * 32) << "PCL no longer pads: this test's premise changed";
  gs::PointCloud ours;
  for (const auto& p : c) ours.xyz.emplace_back(p.x, p.y, p.z);
  for (auto e : {gs::io::PcdEncoding::ascii, gs::io::PcdEncoding::binary, gs::io::PcdEncoding::binary_compressed}) {
    gs::io::write_pcd(dir / "ours.pcd", ours, e);
    pcl::PointCloud<pcl::PointXYZ> back;
    ASSERT_EQ(pcl::io::loadPCDFile(dir.path().string() + "/ours.pcd", back), 0);
    ASSERT_EQ(back.size(), c.size());
    EXPECT_EQ(back[5].x, c[5].x);
  }
}
