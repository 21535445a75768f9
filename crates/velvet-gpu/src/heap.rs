//! The material heap: one logical array of u32 words, built on the CPU ([`HeapBuilder`]) and
//! uploaded split across up to [`HEAP_BINDINGS`] storage buffers ([`Heap`]) of at most the
//! device's binding size each (`heap.wgsl` reads it with `hw(i)`).

use half::f16;

use crate::error::{GpuError, Result};
use crate::layout::HEAP_BINDINGS;

/// Words of the heap under construction.
#[derive(Clone, Debug, Default)]
pub struct HeapBuilder {
    words: Vec<u32>,
}

impl HeapBuilder {
    /// An empty heap.
    pub fn new() -> HeapBuilder {
        HeapBuilder::default()
    }

    /// The words so far.
    pub fn words(&self) -> &[u32] {
        &self.words
    }

    /// Mutable access to the words (for in-place edits at known offsets).
    pub fn words_mut(&mut self) -> &mut [u32] {
        &mut self.words
    }

    /// Number of words so far.
    pub fn len(&self) -> usize {
        self.words.len()
    }

    /// Whether nothing was pushed.
    pub fn is_empty(&self) -> bool {
        self.words.is_empty()
    }

    /// Reserves room for `extra` more words, failing cleanly (no abort) when the heap would pass
    /// 2^32 words (offsets are u32) or the allocation fails.
    fn reserve(&mut self, extra: usize, what: &str) -> Result<u32> {
        let start = self.words.len();
        if start as u64 + extra as u64 > u32::MAX as u64 {
            return Err(GpuError::TooLarge(format!(
                "{what}: the material heap would exceed 2^32 words (16 GiB)"
            )));
        }
        self.words.try_reserve(extra).map_err(|_| {
            GpuError::TooLarge(format!("{what}: cannot allocate {} MiB", (extra * 4) >> 20))
        })?;
        Ok(start as u32)
    }

    /// Appends u32 words; returns the offset of the first.
    pub fn push_u32s(&mut self, data: &[u32], what: &str) -> Result<u32> {
        let at = self.reserve(data.len(), what)?;
        self.words.extend_from_slice(data);
        Ok(at)
    }

    /// Appends f32 values as their bits.
    pub fn push_f32s(&mut self, data: &[f32], what: &str) -> Result<u32> {
        let at = self.reserve(data.len(), what)?;
        self.words.extend(data.iter().map(|x| x.to_bits()));
        Ok(at)
    }

    /// Appends bytes, four per word, little-endian (byte `i` in bits `8 (i % 4)..`), zero padded.
    pub fn push_bytes(&mut self, data: &[u8], what: &str) -> Result<u32> {
        let at = self.reserve(data.len().div_ceil(4), what)?;
        self.words.extend(data.chunks(4).map(|c| {
            let mut b = [0u8; 4];
            b[..c.len()].copy_from_slice(c);
            u32::from_le_bytes(b)
        }));
        Ok(at)
    }

    /// Appends u16 values, two per word (value `i` in bits `16 (i % 2)..`), zero padded.
    pub fn push_u16s(&mut self, data: &[u16], what: &str) -> Result<u32> {
        let at = self.reserve(data.len().div_ceil(2), what)?;
        self.words
            .extend(data.chunks(2).map(|c| c[0] as u32 | (*c.get(1).unwrap_or(&0) as u32) << 16));
        Ok(at)
    }

    /// Appends f16 values packed like [`Self::push_u16s`] (WGSL `unpack2x16float`).
    pub fn push_f16s(&mut self, data: &[f16], what: &str) -> Result<u32> {
        let at = self.reserve(data.len().div_ceil(2), what)?;
        self.words.extend(
            data.chunks(2).map(|c| {
                c[0].to_bits() as u32 | (c.get(1).map_or(0, |h| h.to_bits()) as u32) << 16
            }),
        );
        Ok(at)
    }

    /// Appends zero words until the length is a multiple of `n` words.
    pub fn align(&mut self, n: usize, what: &str) -> Result<()> {
        let pad = self.words.len().next_multiple_of(n.max(1)) - self.words.len();
        self.push_zeros(pad, what).map(|_| ())
    }

    /// Appends `n` zero words.
    pub fn push_zeros(&mut self, n: usize, what: &str) -> Result<u32> {
        let at = self.reserve(n, what)?;
        self.words.resize(self.words.len() + n, 0);
        Ok(at)
    }
}

/// How a heap of some size is split for a device binding limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HeapSplit {
    /// log2 of the words per slice.
    pub shift: u32,
    /// Slices in use (1..=8).
    pub slices: u32,
}

impl HeapSplit {
    /// The split of `words` words for bindings of at most `max_binding_bytes` bytes.
    ///
    /// # Errors
    /// [`GpuError::TooLarge`] when more than [`HEAP_BINDINGS`] slices would be needed.
    pub fn new(words: usize, max_binding_bytes: u64) -> Result<HeapSplit> {
        // At least 4 words per slice: `hw4` reads 4-word-aligned quadruples within one slice.
        let max_words = (max_binding_bytes / 4).max(4);
        // Largest power of two not above the limit, at most 2^31 (so that shifts stay in u32).
        let shift = (63 - max_words.leading_zeros()).min(31);
        let per = 1u64 << shift;
        let slices = (words as u64).div_ceil(per).max(1);
        if slices > HEAP_BINDINGS as u64 {
            return Err(GpuError::TooLarge(format!(
                "the materials need {} MiB of GPU memory, more than {} bindings of {} MiB this \
                 device allows; use fewer or smaller materials",
                (words as u64 * 4) >> 20,
                HEAP_BINDINGS,
                (per * 4) >> 20
            )));
        }
        Ok(HeapSplit { shift, slices: slices as u32 })
    }

    /// Words per slice.
    pub fn slice_words(&self) -> usize {
        1usize << self.shift
    }
}

/// The heap on the GPU: [`HEAP_BINDINGS`] buffers (slices beyond the data are 4-byte dummies).
#[derive(Debug)]
pub struct Heap {
    buffers: Vec<wgpu::Buffer>,
    split: HeapSplit,
    words: usize,
}

impl Heap {
    /// Uploads `words` split for bindings of at most `max_binding_bytes`.
    ///
    /// # Errors
    /// As [`HeapSplit::new`].
    pub fn upload(device: &wgpu::Device, words: &[u32], max_binding_bytes: u64) -> Result<Heap> {
        let split = HeapSplit::new(words.len(), max_binding_bytes)?;
        let per = split.slice_words();
        let mut buffers = Vec::with_capacity(HEAP_BINDINGS);
        for s in 0..HEAP_BINDINGS {
            let lo = (s * per).min(words.len());
            let hi = ((s + 1) * per).min(words.len());
            let chunk: &[u32] =
                if s < split.slices as usize && hi > lo { &words[lo..hi] } else { &[0; 4] };
            // A multiple of 16 bytes: the last quadruple is readable as one vec4 (zero padded).
            let size = (chunk.len().next_multiple_of(4) * 4) as u64;
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("velvet heap slice"),
                size,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: true,
            });
            // The padding stays zero (a buffer mapped at creation starts zeroed).
            buffer
                .slice(..(chunk.len() * 4) as u64)
                .get_mapped_range_mut()
                .map_err(|e| GpuError::Device(format!("mapping a heap slice: {e}")))?
                .copy_from_slice(bytemuck::cast_slice(chunk));
            buffer.unmap();
            buffers.push(buffer);
        }
        Ok(Heap { buffers, split, words: words.len() })
    }

    /// The split in use (the shaders' HEAP_SHIFT and HEAP_SLICES).
    pub fn split(&self) -> HeapSplit {
        self.split
    }

    /// Words uploaded.
    pub fn words(&self) -> usize {
        self.words
    }

    /// Bytes of GPU memory used.
    pub fn bytes(&self) -> u64 {
        self.buffers.iter().map(|b| b.size()).sum()
    }

    /// The eight buffers, binding order.
    pub fn buffers(&self) -> &[wgpu::Buffer] {
        &self.buffers
    }

    /// Writes `data` at word `offset` (for in-place edits), crossing slices as needed.
    pub fn write(&self, queue: &wgpu::Queue, offset: usize, data: &[u32]) {
        let per = self.split.slice_words();
        let mut at = offset;
        let mut rest = data;
        while !rest.is_empty() {
            let s = at / per;
            let within = at % per;
            let n = rest.len().min(per - within);
            queue.write_buffer(
                &self.buffers[s],
                (within * 4) as u64,
                bytemuck::cast_slice(&rest[..n]),
            );
            at += n;
            rest = &rest[n..];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_little_endian_and_padded() {
        let mut h = HeapBuilder::new();
        assert_eq!(h.push_bytes(&[1, 2, 3, 4, 5], "b").unwrap(), 0);
        assert_eq!(h.push_u16s(&[0x1234, 0xabcd, 7], "u").unwrap(), 2);
        assert_eq!(h.push_f16s(&[f16::from_f32(1.0)], "h").unwrap(), 4);
        assert_eq!(h.words(), &[0x0403_0201, 5, 0xabcd_1234, 7, 0x3c00]);
    }

    #[test]
    fn split_follows_the_binding_limit() {
        assert_eq!(HeapSplit::new(10, 128 << 20).unwrap(), HeapSplit { shift: 25, slices: 1 });
        assert_eq!(HeapSplit::new(100, 64).unwrap(), HeapSplit { shift: 4, slices: 7 });
        // 2 GiB - 4 bytes (NVIDIA): 2^28 words per slice.
        assert_eq!(HeapSplit::new(1 << 29, (2 << 30) - 4).unwrap().shift, 28);
        assert!(matches!(HeapSplit::new(1000, 64), Err(GpuError::TooLarge(_))));
    }
}
