// LZF (Marc Lehmann's liblzf format), as PCD's binary_compressed encoding
// uses it. Written here so io/ needs no external library. Internal to io/.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace gs::io::detail {

// Compresses `size` bytes; the result decompresses to exactly them. Never
// fails: incompressible input grows by one byte per 32.
std::vector<uint8_t> lzf_compress(const uint8_t* in, size_t size);

// Decompresses into exactly `out_size` bytes. False when the stream is
// corrupt: a reference before the start, a run past either end, or a
// result of another size.
bool lzf_decompress(const uint8_t* in, size_t in_size, uint8_t* out, size_t out_size);

}  // namespace gs::io::detail
