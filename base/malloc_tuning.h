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
// threads start.
void KeepFrameBuffers();
// A render server's: its per-cell buffers (requests, their blocks named or sent, results, the
// lists of bricks a cell reads) are tens to hundreds of KB each; with glibc's defaults the heap
// top they free is trimmed and grown again cell after cell, a page fault a page (10 us each on a
// VM). After this, blocks under 8 MB (a hash check's 1 MB slabs among them) come from the heap
// and up to 4 MB of freed heap is kept. (A fixed threshold also ends glibc's own raising of it,
// so it must be above every per-cell buffer: at 1 MB, frame 0 without a host index took 3x as
// long.)
void KeepCellBuffers();

}  // namespace shastra

#endif  // SHASTRA_BASE_MALLOC_TUNING_H_
