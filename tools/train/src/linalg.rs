//! The one matrix product of the trainer: row-major or transposed f32 views through the `gemm`
//! crate, on the calling thread.

/// A row-major or transposed view of a matrix for [`matmul`].
#[derive(Clone, Copy)]
pub(crate) struct View<'a> {
    data: &'a [f32],
    /// Distance between rows, between columns.
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    /// `data` as a row-major matrix of `cols` columns.
    pub(crate) fn rows(data: &'a [f32], cols: usize) -> Self {
        Self { data, rs: cols, cs: 1 }
    }
    /// The transpose of `data` read as a row-major matrix of `cols` columns.
    pub(crate) fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self { data, rs: 1, cs: cols }
    }
    fn holds(&self, rows: usize, cols: usize) -> bool {
        rows == 0 || cols == 0 || (rows - 1) * self.rs + (cols - 1) * self.cs < self.data.len()
    }
}

/// dst [m, n] (row-major) = a [m, k] · b [k, n], or dst += a · b when `accumulate`; on the
/// calling thread (the step runs its lanes in parallel instead).
pub(crate) fn matmul(dst: &mut [f32], accumulate: bool, a: View, b: View, m: usize, k: usize, n: usize) {
    assert!(dst.len() >= m * n && a.holds(m, k) && b.holds(k, n), "matmul: a view outside its buffer");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: the assert above keeps every element gemm reads (a, b: (m−1)·rs + (k−1)·cs and
    // the like) and writes (dst: m·n, row-major) inside its slice; dst is borrowed mutably, so
    // it aliases neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}
