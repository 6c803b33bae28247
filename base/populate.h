// base/populate.h — making fresh memory resident in one call instead of a page fault per page.
//
// Where a kernel takes each fault slowly (this project's 2-vCPU VM: about 10 us a 4 KiB page, so a
// 293 MiB store of records costs 0.75 s of faults alone), asking it to populate a range at once
// (MADV_POPULATE_WRITE, Linux 5.14) is an order of magnitude faster (0.5 us a page here). Callers
// about to write a large fresh range — a pool growing, records built for every voxel — populate
// it first; readers of a mapped file populate what they are about to read. Older kernels refuse
// the advice: the pages then fault as before. Nothing else changes.
#ifndef SHASTRA_BASE_POPULATE_H_
#define SHASTRA_BASE_POPULATE_H_

#include <cstddef>
#include <cstdint>
#include <vector>

namespace shastra {

// Makes the whole pages inside [p, p + bytes) resident and writable (a part page at either end is
// left to fault: it may belong to another object). Best effort: no error.
void PopulateForWrite(void* p, size_t bytes);
// The same for reading (MADV_POPULATE_READ): a mapped file's pages in the page cache are mapped
// at once (here 36 GB/s against 1-2 GB/s a fault at a time, 64 KiB around each), anonymous
// memory already resident costs a walk of its page tables. The pages touched by the range, part
// pages included (reading maps nothing that was not readable already).
void PopulateForRead(const void* p, size_t bytes);
// n zero bytes whose pages were made resident before they were zeroed (a volume's voxels, a file's
// bytes about to be read into them, a grid-sized array).
std::vector<uint8_t> ResidentZeros(size_t n);

}  // namespace shastra

#endif  // SHASTRA_BASE_POPULATE_H_
