// base/malloc_tuning.h — how the process's allocator keeps memory a frame frees for the next.
#ifndef SHASTRA_BASE_MALLOC_TUNING_H_
#define SHASTRA_BASE_MALLOC_TUNING_H_

namespace shastra {

// Every frame allocates and frees the same few MB (a 512x512 frame's colour, depth and shading
// buffers, cell results). glibc's defaults give such blocks back to the kernel when they are
// freed (mapped apart above 128 KB, or trimmed off the heap top), and the next frame faults each
// page in again: a fifth of a distributed frame's client CPU. After this, blocks under 32 MB come
// from the heap and up to 64 MB of freed heap is kept; volumes (larger) are still mapped apart and
// given back when freed. Called by the roles that make frames (render, poly) before their
// threads start; not by the daemons: a render server's per-cell buffers are small, and what it
// would keep counts against its memory.
void KeepFrameBuffers();

}  // namespace shastra

#endif  // SHASTRA_BASE_MALLOC_TUNING_H_
