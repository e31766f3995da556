//! Rows of a frame held in a ring, so the streamed detector keeps only the
//! rows in use.

/// Rows of a w-wide frame held in a ring of `rows` rows: frame row y is
/// slot y mod rows (a whole frame is the ring with rows = h). Lets the
/// streamed pipeline keep only the rows in use, in cache.
#[derive(Debug, Clone, Copy)]
pub struct Rows<'a> {
    data: &'a [f32],
    w: usize,
    rows: usize,
    /// ⌊2⁶⁴/rows⌋ + 1: y mod rows by two multiplications (Lemire's fastmod)
    /// instead of a division, which cost a few per cent of the detector
    /// (every row fetched by the window checks and the variance sums).
    m: u64,
}

/// The size of a ring of rows and its fastmod constant, made once per
/// frame by the ring's owner ([`Rows::in_ring`]): the constant takes a
/// division, and views of the rings are made for every row.
#[derive(Debug, Clone, Copy)]
pub struct Ring {
    rows: usize,
    m: u64,
}

impl Ring {
    /// Rows of the ring (at least one).
    #[inline(always)]
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn new(rows: usize) -> Self {
        let rows = rows.max(1);
        Ring {
            rows,
            m: (u64::MAX / rows as u64).wrapping_add(1),
        }
    }
}

impl<'a> Rows<'a> {
    /// A ring of `rows` rows of `w` values (`data` holds rows·w; reading a
    /// row it lacks panics).
    pub fn new(data: &'a [f32], w: usize, rows: usize) -> Self {
        Self::in_ring(data, w, Ring::new(rows))
    }

    /// [`new`](Self::new) with the ring's constant made beforehand.
    #[inline(always)]
    pub fn in_ring(data: &'a [f32], w: usize, ring: Ring) -> Self {
        Rows {
            data,
            w,
            rows: ring.rows,
            m: ring.m,
        }
    }

    /// y mod rows (exact for y, rows < 2³²; larger ones divide).
    #[inline(always)]
    pub(crate) fn slot(&self, y: usize) -> usize {
        if y <= u32::MAX as usize && self.rows <= u32::MAX as usize {
            ((self.m.wrapping_mul(y as u64) as u128 * self.rows as u128) >> 64) as usize
        } else {
            y % self.rows
        }
    }

    /// Frame row `y` (w values).
    #[inline(always)]
    pub fn row(&self, y: usize) -> &'a [f32] {
        let s = self.slot(y) * self.w;
        &self.data[s..s + self.w]
    }

    /// The value at frame row `y`, column `x`.
    #[inline(always)]
    pub fn at(&self, y: usize, x: usize) -> f32 {
        self.data[self.slot(y) * self.w + x]
    }
}
