#include "io/lzf.hpp"

#include <algorithm>
#include <cstring>

namespace gs::io::detail {

// The LZF stream is a sequence of chunks, each led by a control byte:
//   000LLLLL                     literal run of L+1 bytes (1..32) follows
//   LLLooooo oooooooo            back-reference: copy L+2 bytes (L = 1..6)
//   111ooooo LLLLLLLL oooooooo   back-reference: copy L+9 bytes
// from `offset + 1` bytes behind the output position (offset < 8192).
namespace {
constexpr size_t kMaxLiteral = 32;
constexpr size_t kMaxOffset = 8191;
constexpr size_t kMaxMatch = 7 + 255 + 2;  // bytes copied by the longest reference
constexpr int kHashLog = 14;

inline uint32_t hash3(const uint8_t* p) {
  const uint32_t v = (uint32_t(p[0]) << 16) | (uint32_t(p[1]) << 8) | p[2];
  return (v * 2654435761u) >> (32 - kHashLog);
}
}  // namespace

std::vector<uint8_t> lzf_compress(const uint8_t* in, size_t size) {
  std::vector<uint8_t> out(size + size / kMaxLiteral + 16);
  // Position + 1 of the last 3 bytes with each hash (0: none). 32 bits
  // suffice: binary_compressed blocks are at most 4 GiB.
  std::vector<uint32_t> table(size_t(1) << kHashLog, 0);
  size_t op = 1;    // out[0] is the control byte of the first literal run
  size_t lit = 0;   // bytes in the open literal run
  size_t ip = 0;

  auto close_literal = [&]() {
    if (lit) out[op - lit - 1] = uint8_t(lit - 1);
    else --op;  // drop the unused control byte
  };

  while (ip + 2 < size) {
    const uint32_t h = hash3(in + ip);
    const size_t candidate = table[h];
    table[h] = uint32_t(ip + 1);
    if (candidate) {
      const size_t ref = candidate - 1;
      const size_t off = ip - ref - 1;
      if (off <= kMaxOffset && in[ref] == in[ip] && in[ref + 1] == in[ip + 1] &&
          in[ref + 2] == in[ip + 2]) {
        const size_t max_len = std::min(kMaxMatch, size - ip);
        size_t len = 3;
        while (len < max_len && in[ref + len] == in[ip + len]) ++len;
        close_literal();
        const size_t code = len - 2;
        if (code < 7) {
          out[op++] = uint8_t((code << 5) | (off >> 8));
        } else {
          out[op++] = uint8_t((7 << 5) | (off >> 8));
          out[op++] = uint8_t(code - 7);
        }
        out[op++] = uint8_t(off & 0xff);
        // Remember the positions inside the match too: better ratio on
        // repetitive columns (constant rings, zero padding).
        for (size_t k = ip + 1; k < ip + len && k + 2 < size; ++k) table[hash3(in + k)] = uint32_t(k + 1);
        ip += len;
        lit = 0;
        ++op;  // control byte of the next literal run
        continue;
      }
    }
    out[op++] = in[ip++];
    if (++lit == kMaxLiteral) {
      out[op - lit - 1] = uint8_t(lit - 1);
      lit = 0;
      ++op;
    }
  }
  while (ip < size) {
    out[op++] = in[ip++];
    if (++lit == kMaxLiteral) {
      out[op - lit - 1] = uint8_t(lit - 1);
      lit = 0;
      ++op;
    }
  }
  close_literal();
  out.resize(op);
  return out;
}

bool lzf_decompress(const uint8_t* in, size_t in_size, uint8_t* out, size_t out_size) {
  size_t ip = 0, op = 0;
  while (ip < in_size) {
    const size_t ctrl = in[ip++];
    if (ctrl < 32) {
      const size_t len = ctrl + 1;
      if (ip + len > in_size || op + len > out_size) return false;
      std::memcpy(out + op, in + ip, len);
      ip += len;
      op += len;
    } else {
      size_t len = ctrl >> 5;
      if (ip >= in_size) return false;
      if (len == 7) {
        len += in[ip++];
        if (ip >= in_size) return false;
      }
      const size_t back = ((ctrl & 0x1f) << 8) + in[ip++] + 1;
      len += 2;
      if (back > op || op + len > out_size) return false;
      const uint8_t* ref = out + op - back;
      if (back >= len) {
        std::memcpy(out + op, ref, len);
      } else {
        // Byte by byte: the reference overlaps the bytes being written (a run).
        for (size_t k = 0; k < len; ++k) out[op + k] = ref[k];
      }
      op += len;
    }
  }
  return op == out_size;
}

}  // namespace gs::io::detail
