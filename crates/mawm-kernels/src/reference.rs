//! Test support (for this crate's tests and mawm-core's): the kernels' reference loops get a tensor's floats with (i, j) reads that are
//! zero outside the map, and the bit-for-bit check of a kernel against its reference.

use tch::Tensor;

/// A 4-D float tensor's values in (d0, d1, d2, d3) order.
pub struct Floats {
    v: Vec<f32>,
    dims: [i64; 4],
}

impl Floats {
    pub fn of(t: &Tensor) -> Self {
        let s = t.size();
        assert_eq!(s.len(), 4, "a 4-D tensor");
        let v = Vec::try_from(t.contiguous().flatten(0, -1)).expect("float tensor");
        Self {
            v,
            dims: [s[0], s[1], s[2], s[3]],
        }
    }

    /// The value at (a, b, i, j), zero where i or j is outside the last two dimensions.
    pub fn at(&self, a: i64, b: i64, i: i64, j: i64) -> f32 {
        let [_, d1, d2, d3] = self.dims;
        if i < 0 || j < 0 || i >= d2 || j >= d3 {
            0.0
        } else {
            self.v[(((a * d1 + b) * d2 + i) * d3 + j) as usize]
        }
    }
}

/// Asserts that `got` equals `want` bit for bit, saying by how much it is off where not.
pub fn assert_equal(got: &Tensor, want: &Tensor, what: &str) {
    let diff = (got - want).abs().max().double_value(&[]);
    assert!(got.equal(want), "{what}: off by up to {diff}");
}

/// `x` with channels-last strides (NHWC in memory, NCHW in shape), as the kernels take it.
pub fn channels_last(x: &Tensor) -> Tensor {
    let nhwc = x.permute([0, 2, 3, 1]);
    if nhwc.is_contiguous() {
        x.shallow_clone()
    } else {
        nhwc.contiguous().permute([0, 3, 1, 2])
    }
}
