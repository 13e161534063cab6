//! A bit-packed binary mask, 64 pixels a word, over a fixed buffer sized for the largest frame.

use super::{MAX_HEIGHT, MAX_WIDTH};

/// Words per mask row at the largest width.
pub const MAX_WORDS_PER_ROW: usize = MAX_WIDTH.div_ceil(64);
/// Words of the largest mask.
pub const MASK_WORDS: usize = MAX_WORDS_PER_ROW * MAX_HEIGHT;

/// A binary image of up to [`MAX_WIDTH`] x [`MAX_HEIGHT`] pixels. Row `y` occupies
/// `words_per_row()` consecutive words; pixel `x` is bit `x % 64` of word `x / 64`. Bits past
/// the width (the padding of the last word of a row) are always zero.
#[derive(Clone)]
pub struct BitMask {
    words: [u64; MASK_WORDS],
    width: usize,
    height: usize,
    wpr: usize,
}

impl Default for BitMask {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for BitMask {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "BitMask({}x{})", self.width, self.height)
    }
}

impl BitMask {
    /// An empty 0x0 mask (call [`BitMask::reset`] to give it a size).
    pub const fn new() -> Self {
        Self {
            words: [0; MASK_WORDS],
            width: 0,
            height: 0,
            wpr: 0,
        }
    }

    /// Gives the mask a size and clears it. Returns `false` (and leaves it 0x0) when the size
    /// exceeds the capacity.
    pub fn reset(&mut self, width: usize, height: usize) -> bool {
        if width > MAX_WIDTH || height > MAX_HEIGHT {
            self.width = 0;
            self.height = 0;
            self.wpr = 0;
            return false;
        }
        self.width = width;
        self.height = height;
        self.wpr = width.div_ceil(64);
        let n = self.wpr * height;
        self.words[..n].fill(0);
        true
    }

    /// Sets the size without clearing (the contents are then overwritten by the caller).
    pub(crate) fn set_size(&mut self, width: usize, height: usize) -> bool {
        if width > MAX_WIDTH || height > MAX_HEIGHT {
            return false;
        }
        self.width = width;
        self.height = height;
        self.wpr = width.div_ceil(64);
        true
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Words per row (`ceil(width / 64)`).
    pub fn words_per_row(&self) -> usize {
        self.wpr
    }

    /// The mask of the bits of the last word of a row that lie inside the width.
    pub fn last_word_mask(&self) -> u64 {
        match self.width % 64 {
            0 => u64::MAX,
            r => (1u64 << r) - 1,
        }
    }

    /// The words of row `y`, or `None` past the last row.
    pub fn row(&self, y: usize) -> Option<&[u64]> {
        if y >= self.height {
            return None;
        }
        self.words.get(y * self.wpr..(y + 1) * self.wpr)
    }

    /// The words of row `y` for writing (keep the padding bits zero), or `None`.
    pub fn row_mut(&mut self, y: usize) -> Option<&mut [u64]> {
        if y >= self.height {
            return None;
        }
        self.words.get_mut(y * self.wpr..(y + 1) * self.wpr)
    }

    /// All words of the mask in use (`words_per_row() * height()`).
    pub fn words(&self) -> &[u64] {
        &self.words[..(self.wpr * self.height).min(MASK_WORDS)]
    }

    pub(crate) fn words_mut(&mut self) -> &mut [u64] {
        let n = (self.wpr * self.height).min(MASK_WORDS);
        &mut self.words[..n]
    }

    /// Whether pixel `(x, y)` is set (`false` outside the mask).
    pub fn get(&self, x: usize, y: usize) -> bool {
        if x >= self.width {
            return false;
        }
        self.row(y)
            .and_then(|r| r.get(x / 64))
            .is_some_and(|w| (w >> (x % 64)) & 1 == 1)
    }

    /// Sets or clears pixel `(x, y)`; ignored outside the mask.
    pub fn set(&mut self, x: usize, y: usize, value: bool) {
        if x >= self.width {
            return;
        }
        if let Some(w) = self.row_mut(y).and_then(|r| r.get_mut(x / 64)) {
            let bit = 1u64 << (x % 64);
            if value {
                *w |= bit;
            } else {
                *w &= !bit;
            }
        }
    }

    /// Number of set pixels.
    pub fn count_ones(&self) -> usize {
        self.words().iter().map(|w| w.count_ones() as usize).sum()
    }
}
