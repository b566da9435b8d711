//! Morton (Z-order) keys: a spatial order in which neighbouring points mostly stay neighbours,
//! so that lists laid out along it (points, faces) print similar numbers next to each other and
//! compress well.

/// Keys points inside a bounding box.
pub(crate) struct Morton {
    lo: [f64; 3],
    scale: [f64; 3],
}

const MAX: f64 = ((1u32 << 21) - 1) as f64;

impl Morton {
    /// A keyer for points within `(lo, hi)`.
    pub(crate) fn new((lo, hi): ([f64; 3], [f64; 3])) -> Morton {
        let mut scale = [0.0; 3];
        for k in 0..3 {
            if hi[k] > lo[k] {
                scale[k] = MAX / (hi[k] - lo[k]);
            }
        }
        Morton { lo, scale }
    }

    /// The 63-bit key of `p`.
    pub(crate) fn key(&self, p: [f64; 3]) -> u64 {
        let q = |k: usize| ((p[k] - self.lo[k]) * self.scale[k]).clamp(0.0, MAX) as u64;
        spread(q(0)) | spread(q(1)) << 1 | spread(q(2)) << 2
    }
}

/// Spreads the low 21 bits of `x` to every third bit.
fn spread(mut x: u64) -> u64 {
    x &= 0x1f_ffff;
    x = (x | x << 32) & 0x1f00000000ffff;
    x = (x | x << 16) & 0x1f0000ff0000ff;
    x = (x | x << 8) & 0x100f00f00f00f00f;
    x = (x | x << 4) & 0x10c30c30c30c30c3;
    (x | x << 2) & 0x1249249249249249
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_interleave_axes_and_clamp() {
        let m = Morton::new(([0.0; 3], [1.0; 3]));
        assert_eq!(m.key([0.0; 3]), 0);
        assert_eq!(m.key([1.0, 0.0, 0.0]), spread((1 << 21) - 1));
        assert!(m.key([0.1, 0.1, 0.1]) < m.key([0.9, 0.9, 0.9]));
        assert_eq!(m.key([-5.0, 2.0, 0.0]), m.key([0.0, 1.0, 0.0]));
    }
}
