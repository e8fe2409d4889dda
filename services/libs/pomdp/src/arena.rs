//! A growable arena that never moves its contents.
//!
//! A plain `Vec` doubles by copying everything, which for a search tree of a million nodes is a
//! multi-millisecond stall in the middle of a deadline. Fixed-size chunks grow by one allocation
//! of `CHUNK` entries and never copy; indices stay valid forever.

const CHUNK_BITS: u32 = 14;
const CHUNK: usize = 1 << CHUNK_BITS;
const MASK: u32 = (CHUNK as u32) - 1;

/// Chunked storage addressed by `u32` indices.
#[derive(Debug)]
pub(crate) struct ChunkedArena<T> {
    chunks: Vec<Vec<T>>,
    len: u32,
}

impl<T: Copy> ChunkedArena<T> {
    pub(crate) fn new() -> Self {
        Self {
            chunks: Vec::new(),
            len: 0,
        }
    }

    /// Entries ever pushed (live or on a free list).
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.len as usize
    }

    /// Appends `count` copies of `value` in one contiguous run (never straddling chunks, so
    /// `run` can hand out a slice) and returns the first index. `count` must be <= CHUNK.
    pub(crate) fn push_run(&mut self, value: T, count: usize) -> u32 {
        debug_assert!(count <= CHUNK);
        let fits = self.chunks.last().is_some_and(|c| c.len() + count <= CHUNK);
        if !fits {
            // Pad the tail of the current chunk so the run starts in a fresh one.
            if let Some(last) = self.chunks.last_mut() {
                let pad = CHUNK - last.len();
                last.extend(std::iter::repeat_n(value, pad));
                self.len += pad as u32;
            }
            self.chunks.push(Vec::with_capacity(CHUNK));
        }
        let start = self.len;
        if let Some(last) = self.chunks.last_mut() {
            last.extend(std::iter::repeat_n(value, count));
        }
        self.len += count as u32;
        start
    }

    #[inline]
    pub(crate) fn get(&self, index: u32) -> &T {
        &self.chunks[(index >> CHUNK_BITS) as usize][(index & MASK) as usize]
    }

    #[inline]
    pub(crate) fn get_mut(&mut self, index: u32) -> &mut T {
        &mut self.chunks[(index >> CHUNK_BITS) as usize][(index & MASK) as usize]
    }

    /// The `count` entries starting at `start`, which must come from one `push_run`.
    #[inline]
    pub(crate) fn run(&self, start: u32, count: usize) -> &[T] {
        let offset = (start & MASK) as usize;
        &self.chunks[(start >> CHUNK_BITS) as usize][offset..offset + count]
    }

    #[inline]
    pub(crate) fn run_mut(&mut self, start: u32, count: usize) -> &mut [T] {
        let offset = (start & MASK) as usize;
        &mut self.chunks[(start >> CHUNK_BITS) as usize][offset..offset + count]
    }

    /// Forgets every entry but keeps the first chunk's allocation.
    pub(crate) fn clear(&mut self) {
        self.chunks.truncate(1);
        if let Some(first) = self.chunks.first_mut() {
            first.clear();
        }
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_never_straddle_chunks_and_indices_stay_valid() {
        let mut arena = ChunkedArena::new();
        let first = arena.push_run(1u32, CHUNK - 3);
        let second = arena.push_run(2u32, 10);
        assert_eq!(second as usize, CHUNK);
        assert_eq!(*arena.get(first), 1);
        assert_eq!(arena.run(second, 10), &[2; 10]);
        arena.run_mut(second, 10)[9] = 7;
        assert_eq!(*arena.get(second + 9), 7);
        assert_eq!(arena.len(), CHUNK + 10);
    }
}
