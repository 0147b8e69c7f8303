//! A set of the rows of one block of the contact table, as the bits of a `u64`: bit `i` is
//! row `i`. The Hooke kernel sorts a block's rows into the rows its lanes take, the gaps and
//! the rest with a few bit operations a block, and its adding pass reads the rows that may
//! carry a force from the same bits; a test and a list entry a row cost more
//! (docs/performance.md, "Twenty-sixth session").

/// Rows of a block of at most [`RowBits::CAPACITY`] rows, iterated in increasing order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RowBits(pub u64);

impl RowBits {
    /// The most rows a block may have.
    pub const CAPACITY: usize = 64;

    /// Rows `0..len`.
    #[inline(always)]
    pub fn first(len: usize) -> Self {
        assert!(len <= Self::CAPACITY, "a block of {len} rows");
        Self(
            u64::MAX
                .checked_shr(Self::CAPACITY as u32 - len as u32)
                .unwrap_or(0),
        )
    }

    /// Whether no row is in the set.
    #[inline(always)]
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// How many rows are in the set.
    #[inline(always)]
    pub fn count(self) -> usize {
        self.0.count_ones() as usize
    }

    /// Whether row `i` is in the set.
    #[inline(always)]
    pub fn contains(self, i: usize) -> bool {
        i < Self::CAPACITY && self.0 >> i & 1 != 0
    }

    /// The set with row `i` added.
    #[inline(always)]
    pub fn with(self, i: usize) -> Self {
        debug_assert!(i < Self::CAPACITY);
        Self(self.0 | 1 << i)
    }

    /// The rows of either set.
    #[inline(always)]
    pub fn union(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }

    /// The rows of `self` that are not in `other`.
    #[inline(always)]
    pub fn minus(self, other: Self) -> Self {
        Self(self.0 & !other.0)
    }

    /// Whether every row is below `len`.
    #[inline(always)]
    pub fn below(self, len: usize) -> bool {
        len >= Self::CAPACITY || self.0 >> len == 0
    }

    /// The rows of `bits` (bit `j` for row `start + j`).
    #[inline(always)]
    pub fn placed(bits: u32, start: usize) -> Self {
        debug_assert!(start < Self::CAPACITY);
        Self(u64::from(bits) << start)
    }
}

impl RowBits {
    /// Takes out the lowest row of a set that is not empty (of an empty one, it gives
    /// [`RowBits::CAPACITY`], past every block).
    #[inline(always)]
    pub fn take_lowest(&mut self) -> usize {
        debug_assert!(!self.is_empty(), "a row of an empty set");
        let i = self.0.trailing_zeros() as usize;
        self.0 &= self.0.wrapping_sub(1);
        i
    }
}

impl Iterator for RowBits {
    type Item = usize;
    /// Takes out the lowest row.
    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        (!self.is_empty()).then(|| self.take_lowest())
    }
    #[inline(always)]
    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.count(), Some(self.count()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The set holds the rows it is given and gives them back in increasing order.
    #[test]
    fn rows_come_back_in_increasing_order() {
        assert_eq!(RowBits::first(0), RowBits(0));
        assert_eq!(RowBits::first(3), RowBits(0b111));
        assert_eq!(RowBits::first(64), RowBits(u64::MAX));
        let s = RowBits::default().with(63).with(0).with(17);
        assert_eq!(s.collect::<Vec<_>>(), vec![0, 17, 63]);
        assert_eq!(s.count(), 3);
        assert!(s.contains(17) && !s.contains(16) && !s.contains(64));
        assert!(s.below(64) && !s.below(63) && RowBits(0b111).below(3));
        assert_eq!(s.minus(RowBits(1)).collect::<Vec<_>>(), vec![17, 63]);
        assert_eq!(RowBits::placed(0b1010, 60), RowBits(0b1010 << 60));
        assert_eq!(RowBits(0b1).union(RowBits(0b100)), RowBits(0b101));
        assert!(RowBits::default().is_empty() && RowBits::default().next().is_none());
    }

    /// A block longer than the set can hold is refused.
    #[test]
    #[should_panic(expected = "a block of 65 rows")]
    fn a_block_past_the_capacity_is_refused() {
        let _ = RowBits::first(65);
    }
}
