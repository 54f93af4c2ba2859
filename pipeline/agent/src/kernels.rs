//! The arithmetic under the MLP passes: matrix products (this module's AVX-512 kernel, or
//! the `gemm` crate) and the element-wise passes around them (bias + ReLU, ReLU mask, bias
//! gradient, Adam, Polyak).
//!
//! Element-wise kernels are compiled twice, plain and with AVX2 + FMA, and picked at run time
//! (`simd::avx2_dispatch!`; `MAKE_PAPER_SIMD` forces a lower path, see the `simd` crate):
//! without the feature the loops are SSE2 at best. They use only IEEE-exact
//! operations (add, mul, div, sqrt, compare) with no contraction into fused multiply-adds, so
//! both versions give the same bits; sums run in a fixed order (over rows, in row order,
//! one column per lane), so results never depend on the vector width.
//!
//! The workspace builds and tests with the dev profile, which keeps overflow checks and the
//! standard library's debug precondition checks (`ptr::read_unaligned`, null derefs) even at
//! opt-level 3. In the matrix kernel's inner loop those checks made LLVM spill the
//! accumulators (~60 GFLOP/s instead of ~110), so it walks pointers with wrapping arithmetic
//! and loads through masked-load and `_mm_load_ss` intrinsics only.

use gemm::Parallelism;

/// `gemm`'s setting for `threads` (0 and 1: single-threaded).
pub(crate) fn parallelism(threads: usize) -> Parallelism {
    if threads <= 1 { Parallelism::None } else { Parallelism::Rayon(threads) }
}

/// A strided read-only matrix operand: element (i, j) is `data[i * rs + j * cs]`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

impl<'a> Mat<'a> {
    /// A row-major matrix with `cols` columns.
    pub fn rows(data: &'a [f32], cols: usize) -> Mat<'a> {
        Mat { data, rs: cols, cs: 1 }
    }
    /// The transpose of a row-major matrix with `cols` columns.
    pub fn trans(data: &'a [f32], cols: usize) -> Mat<'a> {
        Mat { data, rs: 1, cs: cols }
    }
    fn fits(&self, r: usize, c: usize) -> bool {
        r == 0 || c == 0 || (r - 1) * self.rs + (c - 1) * self.cs < self.data.len()
    }
}

/// `dst (m x n, row-major) (+)= a (m x k) * b (k x n)`: accumulates into `dst` when
/// `accumulate`, overwrites it otherwise.
///
/// Products of at least 16 x 16 outputs run on this module's AVX-512 kernel where the CPU
/// has it (`gemm` 0.19 only has AVX2 kernels on stable Rust and reaches ~33 GFLOP/s on the
/// 256 x 256 x 256 products here, the kernel ~100; see [`avx512`]); smaller ones (the
/// one-row forward of exploration, the 1- and 2A-wide output layers) and other CPUs use
/// `gemm`. Either way each output element is one sum in a fixed order and threads only
/// split the outputs, so the bits do not depend on `par`.
///
/// `then` is applied to the finished sums: the kernel does it while the tile is in
/// registers, the `gemm` path in a pass afterwards, with the same operations (so the same
/// bits) as [`bias_act`] and [`relu_mask`].
///
/// Panics if an operand is shorter than its strides say (an internal invariant: the public
/// entry points check shapes first), so the unsafe calls never read out of bounds.
pub(crate) fn matmul(
    par: Parallelism,
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    a: Mat<'_>,
    b: Mat<'_>,
    then: Then<'_>,
) {
    assert!(dst.len() >= m * n && a.fits(m, k) && b.fits(k, n), "matmul: operand too short");
    assert!(then.fits(m, n), "matmul: epilogue operand too short");
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if m >= 16 && n >= 16 && k > 0 && (a.cs == 1 || a.rs == 1) && simd::avx512() {
        let threads = match par {
            Parallelism::Rayon(t) => t,
            Parallelism::None => 1,
        };
        avx512::matmul((m, n, k), dst, a, b, then, threads);
        return;
    }
    if k == 0 {
        dst[..m * n].fill(0.0);
    } else {
        gemm_crate(par, (m, n, k), dst, a, b);
    }
    match then {
        Then::Store => {}
        Then::BiasAct { bias, relu } => bias_act(&mut dst[..m * n], bias, relu),
        Then::ReluMask(h) => relu_mask(&mut dst[..m * n], h),
    }
}

/// What happens to a product's sums before they are stored.
#[derive(Clone, Copy)]
pub(crate) enum Then<'a> {
    Store,
    /// `act(z + bias[j])` (a layer's forward): see [`bias_act`].
    BiasAct {
        bias: &'a [f32],
        relu: bool,
    },
    /// `h > 0 ? z : 0` with `h` the `m x n` layer output (ReLU backward): see [`relu_mask`].
    ReluMask(&'a [f32]),
}

impl Then<'_> {
    fn fits(&self, m: usize, n: usize) -> bool {
        match self {
            Then::Store => true,
            Then::BiasAct { bias, .. } => bias.len() == n,
            Then::ReluMask(h) => h.len() >= m * n,
        }
    }
}

fn gemm_crate(par: Parallelism, (m, n, k): (usize, usize, usize), dst: &mut [f32], a: Mat<'_>, b: Mat<'_>) {
    // SAFETY: every index the product touches is in bounds (asserted above); `dst` does not
    // alias the operands (it is a distinct `&mut`).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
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
            par,
        )
    }
}

/// A single-threaded GEMM for the SAC's shapes (m, n, k of a few hundred), with a 12 x 32
/// AVX-512 microkernel: 24 accumulators, two vector loads of packed B and twelve broadcasts
/// of A per step of k, so the FMA units rather than the loads bound it.
///
/// B is packed per block of `KC` rows into panels of 32 columns (zero-padded at the right
/// edge) in a thread-local buffer reused across calls. A is read in place (row-major or
/// transposed, both cache-friendly at these sizes), so nothing else is copied. Output
/// element (i, j) is `sum_kk a[i, kk] b[kk, j]` with one FMA per `kk` in increasing order
/// within a block of `KC`, blocks added to `dst` in order: fixed, whatever the alignment,
/// the position of the row in its tile or the padding.
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use super::{Mat, Then};
    use std::arch::x86_64::*;
    use std::cell::RefCell;

    const MR: usize = 12;
    const NR: usize = 32;
    /// Depth of one block: the B panel being multiplied (512 x 32 floats) stays in L2.
    const KC: usize = 512;

    thread_local! {
        static PACK: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
    }

    /// `dst = then(a b)` (see [`super::matmul`]); `threads` > 1 computes the bands of 12
    /// output rows in parallel on the current rayon pool (each band exactly as alone).
    pub(crate) fn matmul(
        (m, n, k): (usize, usize, usize),
        dst: &mut [f32],
        a: Mat<'_>,
        b: Mat<'_>,
        then: Then<'_>,
        threads: usize,
    ) {
        PACK.with(|p| {
            let pb = &mut *p.borrow_mut();
            pb.resize(n.div_ceil(NR) * NR * KC.min(k), 0.0);
            let mut k0 = 0;
            while k0 < k {
                let kc = KC.min(k - k0);
                // SAFETY: AVX-512F is present (checked by the caller), b.fits(k, n) was
                // asserted by the caller, and pb was sized for the panels just above.
                unsafe { pack_b(b, k0, kc, n, pb) };
                let then = if k0 + kc == k { then } else { Then::Store };
                let job = Job { a, pb: &pb[..], n, k0, kc, accumulate: k0 > 0, then };
                let bands = dst[..m * n].chunks_mut(MR * n).enumerate();
                if threads > 1 && m > MR {
                    use rayon::prelude::*;
                    let per = m.div_ceil(MR).div_ceil(threads);
                    dst[..m * n].par_chunks_mut(MR * n).enumerate().with_min_len(per).for_each(|(i, d)| job.band(i, d));
                } else {
                    bands.for_each(|(i, d)| job.band(i, d));
                }
                k0 += kc;
            }
        })
    }

    /// One block of depth `kc` of a product, B packed.
    struct Job<'a> {
        a: Mat<'a>,
        pb: &'a [f32],
        n: usize,
        k0: usize,
        kc: usize,
        accumulate: bool,
        then: Then<'a>,
    }

    impl Job<'_> {
        /// Output rows `12 i ..` (`band`: up to 12 rows of `n`) across all panels.
        fn band(&self, i: usize, band: &mut [f32]) {
            let (a, n, kc) = (self.a, self.n, self.kc);
            let (i0, mr) = (i * MR, band.len() / n);
            for p in 0..n.div_ceil(NR) {
                let j0 = p * NR;
                let (mut bias, mut relu, mut mask) = (std::ptr::null(), false, std::ptr::null());
                // SAFETY (offsets): the bias has n values, the mask m x n (then.fits).
                match self.then {
                    Then::Store => {}
                    Then::BiasAct { bias: b, relu: r } => (bias, relu) = (unsafe { b.as_ptr().add(j0) }, r),
                    Then::ReluMask(h) => mask = unsafe { h.as_ptr().add(i0 * n + j0) },
                }
                let nr = NR.min(n - j0);
                let t = Tile { kc, nr, ldc: n, accumulate: self.accumulate, bias, relu, mask };
                // SAFETY: AVX-512F is present (checked by the caller). A's rows i0..i0+mr and
                // columns k0..k0+kc are inside `a` (a.fits(m, k) was asserted by the caller),
                // the pack holds kc x 32 values per panel, and the tile's mr rows and nr
                // columns lie inside `band` (mr x n), the bias and the mask.
                unsafe {
                    let ap = a.data.as_ptr().add(i0 * a.rs + self.k0 * a.cs);
                    let c = band.as_mut_ptr().add(j0);
                    micro_any(mr, ap, a, self.pb.as_ptr().add(p * NR * kc), c, t);
                }
            }
        }
    }

    /// `pb[p][kk][0..32] = b[k0 + kk, 32 p + j]`, zero beyond column n: contiguous rows of B
    /// with two masked vector loads, a transposed B (`rs == 1`: the weight of `x W^T`) with
    /// two masked gathers per row of the panel.
    ///
    /// Safety: AVX-512F present; `b` holds at least `k0 + kc` rows of `n` columns
    /// (`b.fits(k, n)`), `pb` at least `n.div_ceil(32) * 32 * kc` values.
    #[target_feature(enable = "avx512f")]
    unsafe fn pack_b(b: Mat<'_>, k0: usize, kc: usize, n: usize, pb: &mut [f32]) {
        let (data, out) = (b.data.as_ptr(), pb.as_mut_ptr());
        for p in 0..n.div_ceil(NR) {
            let j0 = p * NR;
            let nr = NR.min(n - j0);
            let (m0, m1) = masks(nr);
            let panel = out.wrapping_add(p * NR * kc);
            if b.cs == 1 {
                let mut src = data.wrapping_add(k0 * b.rs + j0);
                let mut dst = panel;
                for _ in 0..kc {
                    // SAFETY: row k0 + kk, columns j0..j0 + nr of B (masked), and 32 values
                    // of the panel.
                    unsafe {
                        _mm512_mask_storeu_ps(dst, 0xffff, _mm512_maskz_loadu_ps(m0, src));
                        let hi = _mm512_maskz_loadu_ps(m1, src.wrapping_add(16));
                        _mm512_mask_storeu_ps(dst.wrapping_add(16), 0xffff, hi);
                    }
                    src = src.wrapping_add(b.rs);
                    dst = dst.wrapping_add(NR);
                }
            } else if b.rs == 1 {
                // element (kk, j) at base + j cs + kk; i32 offsets (a weight is far smaller)
                let base = data.wrapping_add(k0 + j0 * b.cs);
                let cs = b.cs as i32;
                let lanes = _mm512_set_epi32(15, 14, 13, 12, 11, 10, 9, 8, 7, 6, 5, 4, 3, 2, 1, 0);
                let mut lo = _mm512_mullo_epi32(lanes, _mm512_set1_epi32(cs));
                let mut hi = _mm512_add_epi32(lo, _mm512_set1_epi32(16 * cs));
                let (one, zero) = (_mm512_set1_epi32(1), _mm512_setzero_ps());
                let mut dst = panel;
                for _ in 0..kc {
                    // SAFETY: the gathered (unmasked) lanes are B's columns j0..j0 + nr at
                    // row k0 + kk; the stores are 32 values of the panel.
                    unsafe {
                        let v0 = _mm512_mask_i32gather_ps::<4>(zero, m0, lo, base);
                        let v1 = _mm512_mask_i32gather_ps::<4>(zero, m1, hi, base);
                        _mm512_mask_storeu_ps(dst, 0xffff, v0);
                        _mm512_mask_storeu_ps(dst.wrapping_add(16), 0xffff, v1);
                    }
                    lo = _mm512_add_epi32(lo, one);
                    hi = _mm512_add_epi32(hi, one);
                    dst = dst.wrapping_add(NR);
                }
            } else {
                let panel = &mut pb[p * NR * kc..(p + 1) * NR * kc];
                for (kk, row) in panel.chunks_exact_mut(NR).enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        *v = if j < nr { b.data[(k0 + kk) * b.rs + (j0 + j) * b.cs] } else { 0.0 };
                    }
                }
            }
        }
    }

    /// Lane masks of the two 16-wide halves of a 32-column tile with `nr` valid columns.
    fn masks(nr: usize) -> (__mmask16, __mmask16) {
        let m0 = if nr >= 16 { 0xffff } else { (1u32 << nr) as u16 - 1 };
        let m1 = if nr >= 32 {
            0xffff
        } else if nr > 16 {
            (1u32 << (nr - 16)) as u16 - 1
        } else {
            0
        };
        (m0, m1)
    }

    /// The shape of one output tile's job and its epilogue (null pointers: none).
    #[derive(Clone, Copy)]
    struct Tile {
        kc: usize,
        nr: usize,
        ldc: usize,
        accumulate: bool,
        /// `bias[j0..]`: add it, then ReLU if `relu`.
        bias: *const f32,
        relu: bool,
        /// The layer output at the tile (row stride `ldc`): zero where it is not > 0.
        mask: *const f32,
    }

    /// [`micro`] with as many rows as the tile has (the bottom tile of m = 256 has 4) and
    /// A's layout as a compile-time choice.
    unsafe fn micro_any(mr: usize, ap: *const f32, a: Mat<'_>, pb: *const f32, c: *mut f32, t: Tile) {
        macro_rules! go {
            ($($r:literal)*) => {
                match (mr, a.cs == 1) {
                    $(($r, true) => micro::<$r, true>(ap, a.rs, pb, c, t),
                      ($r, false) => micro::<$r, false>(ap, a.cs, pb, c, t),)*
                    _ => {}
                }
            };
        }
        // SAFETY: as `micro`'s (the caller's guarantees, R = mr <= 12).
        unsafe { go!(1 2 3 4 5 6 7 8 9 10 11 12) }
    }

    /// The `R x nr` tile at `c` (row stride `ldc`) of `A (R x kc) * pb (kc x 32)`, added to
    /// the tile when `accumulate`. A's element (i, kk) is at `ap + i * stride + kk` when
    /// `ROW_MAJOR`, else at `ap + i + kk * stride`. Columns beyond `nr` are computed (from the
    /// zero padding) but never stored.
    #[target_feature(enable = "avx512f")]
    unsafe fn micro<const R: usize, const ROW_MAJOR: bool>(
        ap: *const f32,
        stride: usize,
        pb: *const f32,
        c: *mut f32,
        t: Tile,
    ) {
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        // The loop walks pointers with wrapping arithmetic only: the dev profile keeps
        // overflow checks and `ptr::add`'s debug checks, and a check per multiply-add in
        // here makes LLVM spill the accumulators (3x slower). The caller guarantees every
        // address below is inside its operand.
        let rows: [*const f32; R] = std::array::from_fn(|i| ap.wrapping_add(i.wrapping_mul(stride)));
        let (mut bp, mut col) = (pb, ap);
        unsafe {
            for kk in 0..t.kc {
                // masked loads with a full mask: `_mm512_loadu_ps` is a `read_unaligned`,
                // whose dev-profile checks (null, overlap with its stack temporary) cost a
                // round trip through the stack per load
                let b0 = _mm512_maskz_loadu_ps(0xffff, bp);
                let b1 = _mm512_maskz_loadu_ps(0xffff, bp.wrapping_add(16));
                for i in 0..R {
                    let a = if ROW_MAJOR { rows[i].wrapping_add(kk) } else { col.wrapping_add(i) };
                    // through an intrinsic, not `*a`: a deref in this crate gets the dev
                    // profile's null-pointer check, a compare and branch per element
                    let av = _mm512_broadcastss_ps(_mm_load_ss(a));
                    acc[i][0] = _mm512_fmadd_ps(av, b0, acc[i][0]);
                    acc[i][1] = _mm512_fmadd_ps(av, b1, acc[i][1]);
                }
                bp = bp.wrapping_add(NR);
                col = col.wrapping_add(stride);
            }
            let nr = t.nr;
            let (m0, m1) = masks(nr);
            let zero = _mm512_setzero_ps();
            let (bias0, bias1) = if t.bias.is_null() {
                (zero, zero)
            } else {
                (_mm512_maskz_loadu_ps(m0, t.bias), _mm512_maskz_loadu_ps(m1, t.bias.add(16)))
            };
            for (i, row) in acc.iter().enumerate() {
                let p = c.add(i * t.ldc);
                let (mut v0, mut v1) = (row[0], row[1]);
                if t.accumulate {
                    v0 = _mm512_add_ps(_mm512_maskz_loadu_ps(m0, p), v0);
                    v1 = _mm512_add_ps(_mm512_maskz_loadu_ps(m1, p.add(16)), v1);
                }
                if !t.bias.is_null() {
                    // as bias_act: s = z + b, then s > 0 ? s : 0 (NaN and -0 give +0)
                    v0 = _mm512_add_ps(v0, bias0);
                    v1 = _mm512_add_ps(v1, bias1);
                    if t.relu {
                        v0 = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(v0, zero), v0);
                        v1 = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(v1, zero), v1);
                    }
                }
                if !t.mask.is_null() {
                    // as relu_mask: h > 0 ? g : 0
                    let h = t.mask.add(i * t.ldc);
                    let h0 = _mm512_maskz_loadu_ps(m0, h);
                    let h1 = _mm512_maskz_loadu_ps(m1, h.add(16));
                    v0 = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(h0, zero), v0);
                    v1 = _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(h1, zero), v1);
                }
                _mm512_mask_storeu_ps(p, m0, v0);
                _mm512_mask_storeu_ps(p.add(16), m1, v1);
            }
        }
    }
}

// `!(x > 0)` on purpose here and below: NaN must take the zero branch.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
#[inline(always)]
fn bias_act_impl(z: &mut [f32], bias: &[f32], relu: bool) {
    let n = bias.len();
    if n == 0 {
        return;
    }
    for row in z.chunks_exact_mut(n) {
        for (v, &b) in row.iter_mut().zip(bias) {
            let s = *v + b;
            *v = if relu && !(s > 0.0) { 0.0 } else { s };
        }
    }
}

simd::avx2_dispatch! {
    /// `z[r, j] = act(z[r, j] + bias[j])` with `act` ReLU or the identity. ReLU maps NaN
    /// and -0 to +0 (as `x > 0 ? x : 0`).
    pub(crate) fn bias_act(z: &mut [f32], bias: &[f32], relu: bool) => bias_act_impl
}

#[allow(clippy::neg_cmp_op_on_partial_ord)]
#[inline(always)]
fn relu_mask_impl(g: &mut [f32], h: &[f32]) {
    for (g, &h) in g.iter_mut().zip(h) {
        if !(h > 0.0) {
            *g = 0.0;
        }
    }
}

simd::avx2_dispatch! {
    /// ReLU backward from the layer's output: `g = h > 0 ? g : 0` (PyTorch's convention,
    /// gradient 0 at exactly 0).
    pub(crate) fn relu_mask(g: &mut [f32], h: &[f32]) => relu_mask_impl
}

#[inline(always)]
fn col_sums_impl(g: &[f32], out: &mut [f32]) {
    let n = out.len();
    out.fill(0.0);
    if n == 0 {
        return;
    }
    for row in g.chunks_exact(n) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

simd::avx2_dispatch! {
    /// `out[j] = sum_r g[r, j]` (the bias gradient), summed over rows in row order.
    pub(crate) fn col_sums(g: &[f32], out: &mut [f32]) => col_sums_impl
}

/// The scalars of one Adam step (PyTorch's `torch.optim.Adam`, no weight decay, no amsgrad).
#[derive(Clone, Copy, Debug)]
pub(crate) struct AdamScalars {
    pub beta1: f32,
    pub beta2: f32,
    /// `lr / (1 - beta1^t)`.
    pub step_size: f32,
    /// `sqrt(1 - beta2^t)`.
    pub bc2_sqrt: f32,
    pub eps: f32,
}

#[inline(always)]
fn adam_impl(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamScalars) {
    let n = p.len().min(g.len()).min(m.len()).min(v.len());
    let (p, g, m, v) = (&mut p[..n], &g[..n], &mut m[..n], &mut v[..n]);
    let (c1, c2) = (1.0 - s.beta1, 1.0 - s.beta2);
    for i in 0..n {
        let gi = g[i];
        // exp_avg.lerp_(grad, 1 - beta1), exp_avg_sq.mul_(beta2).addcmul_(grad, grad, 1 - beta2)
        let mi = m[i] + c1 * (gi - m[i]);
        let vi = v[i] * s.beta2 + c2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        // denom = exp_avg_sq.sqrt() / bias_correction2_sqrt + eps; param -= step_size * m / denom
        let denom = vi.sqrt() / s.bc2_sqrt + s.eps;
        p[i] -= s.step_size * (mi / denom);
    }
}

simd::avx2_dispatch! {
    /// One fused in-place Adam step over a flat parameter vector: one pass updates the first
    /// and second moments and the parameters, with PyTorch's formula and operation order.
    pub(crate) fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], s: AdamScalars) => adam_impl
}

#[inline(always)]
fn polyak_impl(target: &mut [f32], online: &[f32], tau: f32) {
    let keep = 1.0 - tau;
    for (t, &o) in target.iter_mut().zip(online) {
        // SB3: target.mul_(1 - tau); target.add_(online, alpha=tau)
        *t = *t * keep + tau * o;
    }
}

simd::avx2_dispatch! {
    /// `target = (1 - tau) target + tau online`, element-wise in place.
    pub(crate) fn polyak(target: &mut [f32], online: &[f32], tau: f32) => polyak_impl
}

#[cfg(test)]
mod timing {
    use super::*;
    #[test]
    #[ignore]
    fn gemm_shapes() {
        let (b, n) = (256usize, 256usize);
        let x: Vec<f32> = (0..b * n).map(|i| (i % 7) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..n * n).map(|i| (i % 5) as f32 * 0.1).collect();
        let mut out = vec![0f32; b * n];
        let reps = 200;
        type Case<'a> = (&'a str, Mat<'a>, Mat<'a>, (usize, usize, usize));
        let cases: [Case; 3] = [
            ("x W^T", Mat::rows(&x, n), Mat::trans(&w, n), (b, n, n)),
            ("g^T x", Mat::trans(&x, n), Mat::rows(&x, n), (n, n, b)),
            ("g W", Mat::rows(&x, n), Mat::rows(&w, n), (b, n, n)),
        ];
        for (name, a, bb, dims) in cases {
            let t = std::time::Instant::now();
            for _ in 0..reps {
                matmul(Parallelism::None, dims, &mut out, a, bb, Then::Store);
            }
            let s = t.elapsed().as_secs_f64() / reps as f64;
            println!("{name}: {:.3} ms, {:.1} GFLOP/s", s * 1e3, 2.0 * (b * n * n) as f64 / s / 1e9);
        }
    }
}

/// The AVX-512 product against `gemm`, the product every other path uses: both within the
/// rounding bound of an f32 dot product (`k` ulps of the sum of magnitudes) of the exact sum,
/// for each operand layout, both epilogues, odd edges and a depth of two blocks (`KC` = 512).
#[cfg(test)]
mod paths {
    use super::*;

    #[cfg(target_arch = "x86_64")]
    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (s >> 8) as f32 / (1u32 << 24) as f32 * 2.0 - 1.0
            })
            .collect()
    }

    #[cfg(target_arch = "x86_64")]
    fn at(m: Mat<'_>, i: usize, j: usize) -> f64 {
        f64::from(m.data[i * m.rs + j * m.cs])
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_avx512_product_agrees_with_gemm_to_rounding() {
        if simd::detected() < simd::Level::Avx512 {
            eprintln!("skipped: this CPU has no AVX-512");
            return;
        }
        for (m, n, k) in [(16, 16, 1), (37, 45, 600), (256, 256, 256), (17, 33, 7)] {
            let (xa, xb, bias, h) = (values(m * k, 1), values(k * n, 2), values(n, 3), values(m * n, 4));
            let layouts = [
                (Mat::rows(&xa, k), Mat::rows(&xb, n)),
                (Mat::trans(&xa, m), Mat::rows(&xb, n)),
                (Mat::rows(&xa, k), Mat::trans(&xb, k)),
            ];
            for (a, b) in layouts {
                let thens = [Then::Store, Then::BiasAct { bias: &bias, relu: true }, Then::ReluMask(&h)];
                for then in thens {
                    let mut ours = vec![0f32; m * n];
                    avx512::matmul((m, n, k), &mut ours, a, b, then, 1);
                    let mut theirs = vec![0f32; m * n];
                    gemm_crate(Parallelism::None, (m, n, k), &mut theirs, a, b);
                    match then {
                        Then::Store => {}
                        Then::BiasAct { bias, relu } => bias_act(&mut theirs, bias, relu),
                        Then::ReluMask(h) => relu_mask(&mut theirs, h),
                    }
                    for i in 0..m {
                        for j in 0..n {
                            let exact: f64 = (0..k).map(|kk| at(a, i, kk) * at(b, kk, j)).sum();
                            let size: f64 = (0..k).map(|kk| (at(a, i, kk) * at(b, kk, j)).abs()).sum();
                            let exact = match then {
                                Then::Store => exact,
                                Then::BiasAct { bias, .. } => (exact + f64::from(bias[j])).max(0.0),
                                Then::ReluMask(h) => {
                                    if h[i * n + j] > 0.0 {
                                        exact
                                    } else {
                                        0.0
                                    }
                                }
                            };
                            let bound = (k as f64 + 2.0) * f64::from(f32::EPSILON) * (size + 1.0);
                            let (o, t) = (f64::from(ours[i * n + j]), f64::from(theirs[i * n + j]));
                            assert!(
                                (o - exact).abs() <= bound,
                                "({m}, {n}, {k}) [{i}, {j}]: AVX-512 {o}, exact {exact}"
                            );
                            assert!((t - exact).abs() <= bound, "({m}, {n}, {k}) [{i}, {j}]: gemm {t}, exact {exact}");
                        }
                    }
                }
            }
        }
    }
}
