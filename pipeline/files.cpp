#include "pipeline/files.hpp"

#include <fcntl.h>
#include <signal.h>
#include <unistd.h>
#include <xxhash.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <vector>

#include "pipeline/errors.hpp"

namespace gs {
namespace fs = std::filesystem;

// A folder or file the system refuses (permissions, read-only or full
// disk) is the environment's problem, not the program's: exit 3 with the
// system's reason.
[[noreturn]] static void cannot_write(const fs::path& path, const std::string& what, int err) {
  throw InputError(path, "cannot " + what + ": " + std::strerror(err));
}

void create_folder(const fs::path& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw InputError(dir, "cannot create the folder: " + ec.message());
}

AtomicFile::AtomicFile(fs::path final_path) : final_(std::move(final_path)) {
  tmp_ = final_;
  tmp_ += ".tmp." + std::to_string(::getpid());
  if (!final_.parent_path().empty()) create_folder(final_.parent_path());
}

AtomicFile::~AtomicFile() {
  if (!committed_) {
    std::error_code ec;
    fs::remove(tmp_, ec);
  }
}

void AtomicFile::commit() {
  const int fd = ::open(tmp_.c_str(), O_RDONLY);
  if (fd < 0) cannot_write(tmp_, "reopen to flush", errno);
  const int synced = ::fsync(fd), err = errno;
  ::close(fd);
  if (synced != 0) cannot_write(tmp_, "flush to disk", err);
  std::error_code ec;
  fs::rename(tmp_, final_, ec);
  if (ec) throw InputError(final_, "cannot rename into place: " + ec.message());
  committed_ = true;
}

void write_file_atomic(const fs::path& path, const std::string& content) {
  AtomicFile file(path);
  // POSIX calls, so that a failure carries the system's reason (errno).
  const int fd = ::open(file.tmp_path().c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) {
    const int err = errno;
    const fs::path dir = path.parent_path().empty() ? fs::path(".") : path.parent_path();
    cannot_write(err == EACCES || err == EROFS ? dir : file.tmp_path(),
                 err == EACCES || err == EROFS ? "write in this folder" : "create a file", err);
  }
  const char* p = content.data();
  size_t left = content.size();
  while (left > 0) {
    const ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = n < 0 ? errno : EIO;
      ::close(fd);
      cannot_write(path, "write", err);
    }
    p += n;
    left -= size_t(n);
  }
  if (::close(fd) != 0) cannot_write(path, "write", errno);
  file.commit();
}

size_t remove_stale_temporaries(const fs::path& dir) {
  size_t removed = 0;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    const size_t at = name.rfind(".tmp.");
    if (at == std::string::npos || !it->is_regular_file(ec)) continue;
    const std::string digits = name.substr(at + 5);
    if (digits.empty() || digits.size() > 9 || digits.find_first_not_of("0123456789") != std::string::npos) continue;
    const long pid = std::stol(digits);
    // Alive (or not ours to signal): maybe a concurrent run, e.g. another floor.
    if (pid == ::getpid() || ::kill(pid_t(pid), 0) == 0 || errno != ESRCH) continue;
    std::error_code rm;
    if (fs::remove(it->path(), rm)) ++removed;
  }
  return removed;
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
