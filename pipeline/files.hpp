// Atomic output and content hashes.
//
// Every artifact is written to a temporary name beside its final path,
// flushed to disk and renamed when whole, so a killed stage leaves nothing
// that looks done.
#pragma once

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>

namespace gs {

class AtomicFile {
 public:
  explicit AtomicFile(std::filesystem::path final_path);
  ~AtomicFile();  // removes the temporary unless committed
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  const std::filesystem::path& tmp_path() const { return tmp_; }
  const std::filesystem::path& final_path() const { return final_; }
  // fsync the temporary and rename it over the final path.
  void commit();

 private:
  std::filesystem::path final_, tmp_;
  bool committed_ = false;
};

// Creates `dir` and its parents; InputError naming it and the system's
// reason (e.g. Permission denied) when it cannot.
void create_folder(const std::filesystem::path& dir);
// Writes `content` to `path` atomically. A folder or file the system refuses
// is an InputError (exit 3) naming it and the system's reason.

void write_file_atomic(const std::filesystem::path& path, const std::string& content);
// Removes the temporaries `*.tmp.<pid>` under `dir` that a killed run left:
// those whose pid is no running process. Returns how many.
size_t remove_stale_temporaries(const std::filesystem::path& dir);
// Reads a whole file; InputError naming the file when it cannot be read.
std::string read_file(const std::filesystem::path& path);

// 64-bit XXH3 of a file's bytes, as 16 hex digits; InputError when unreadable.
std::string hash_file(const std::filesystem::path& path);
std::string hash_bytes(const void* data, size_t size);

}  // namespace gs
