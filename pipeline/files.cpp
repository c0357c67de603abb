#include "pipeline/files.hpp"

#include <fcntl.h>
#include <unistd.h>
#include <xxhash.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <vector>

#include "pipeline/errors.hpp"

namespace gs {
namespace fs = std::filesystem;

AtomicFile::AtomicFile(fs::path final_path) : final_(std::move(final_path)) {
  tmp_ = final_;
  tmp_ += ".tmp." + std::to_string(::getpid());
  if (!final_.parent_path().empty()) fs::create_directories(final_.parent_path());
}

AtomicFile::~AtomicFile() {
  if (!committed_) {
    std::error_code ec;
    fs::remove(tmp_, ec);
  }
}

void AtomicFile::commit() {
  const int fd = ::open(tmp_.c_str(), O_RDONLY);
  if (fd < 0) throw std::runtime_error(tmp_.string() + ": cannot reopen to flush: " + std::strerror(errno));
  ::fsync(fd);
  ::close(fd);
  std::error_code ec;
  fs::rename(tmp_, final_, ec);
  if (ec) throw std::runtime_error(final_.string() + ": cannot rename into place: " + ec.message());
  committed_ = true;
}

void write_file_atomic(const fs::path& path, const std::string& content) {
  AtomicFile file(path);
  {
    std::ofstream out(file.tmp_path(), std::ios::binary);
    out.write(content.data(), std::streamsize(content.size()));
    out.flush();
    if (!out) throw std::runtime_error(path.string() + ": write failed");
  }
  file.commit();
}

std::string read_file(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "cannot open for reading");
  std::string s((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw InputError(path, "read failed");
  return s;
}

static std::string hex64(uint64_t h) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

std::string hash_bytes(const void* data, size_t size) { return hex64(XXH3_64bits(data, size)); }

std::string hash_file(const fs::path& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (!f) throw InputError(path, std::string("cannot open for hashing: ") + std::strerror(errno));
  XXH3_state_t* state = XXH3_createState();
  XXH3_64bits_reset(state);
  std::vector<char> buf(1 << 20);
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), f)) > 0) XXH3_64bits_update(state, buf.data(), n);
  const bool failed = std::ferror(f);
  std::fclose(f);
  const uint64_t h = XXH3_64bits_digest(state);
  XXH3_freeState(state);
  if (failed) throw InputError(path, "read failed while hashing");
  return hex64(h);
}

}  // namespace gs
