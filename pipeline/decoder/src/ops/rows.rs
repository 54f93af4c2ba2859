//! The row kernels of [`TemporalConv`](super::TemporalConv) and
//! [`ChannelMix`](super::ChannelMix): a 1-D correlation of one input row with one filter and
//! its weight gradient (plain, AVX2 + FMA, and for two filters at a time AVX-512), `axpy` and
//! `dot`.

/// `out[t] += sum_j w[j] * xpad[t + j]` for every `t < out.len()`, with `xpad` at least
/// `out.len() + w.len() - 1` long. Blocks of 32 outputs keep four independent vector
/// accumulators in registers (the FMA latency would otherwise bound the loop). `K` > 0 fixes
/// the kernel length at compile time; `K` = 0 takes it from `w`.
#[inline(always)]
pub(super) fn corr_row<const K: usize>(xpad: &[f32], w: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        let k = if K > 0 { K } else { w.len() };
        if k > 0 && w.len() >= k && xpad.len() + 1 >= out.len() + k && simd::avx2() {
            // SAFETY: the features are present and the lengths were checked just above.
            unsafe { avx::corr_row(xpad, &w[..k], out) };
            return;
        }
    }
    corr_row_scalar::<K>(xpad, w, out)
}

#[inline(always)]
fn corr_row_scalar<const K: usize>(xpad: &[f32], w: &[f32], out: &mut [f32]) {
    let k = if K > 0 { K } else { w.len() };
    let w = &w[..k];
    let n = out.len();
    let xpad = &xpad[..n + k - 1];
    let mut t0 = 0;
    while t0 + 32 <= n {
        let mut acc = [0f32; 32];
        acc.copy_from_slice(&out[t0..t0 + 32]);
        let xs = &xpad[t0..t0 + 32 + k - 1];
        for (j, &wj) in w.iter().enumerate() {
            let xv: &[f32; 32] = xs[j..j + 32].try_into().unwrap();
            for l in 0..32 {
                acc[l] = wj.mul_add(xv[l], acc[l]);
            }
        }
        out[t0..t0 + 32].copy_from_slice(&acc);
        t0 += 32;
    }
    while t0 + 8 <= n {
        let mut acc = [0f32; 8];
        acc.copy_from_slice(&out[t0..t0 + 8]);
        let xs = &xpad[t0..t0 + 8 + k - 1];
        for (j, &wj) in w.iter().enumerate() {
            let xv: &[f32; 8] = xs[j..j + 8].try_into().unwrap();
            for l in 0..8 {
                acc[l] = wj.mul_add(xv[l], acc[l]);
            }
        }
        out[t0..t0 + 8].copy_from_slice(&acc);
        t0 += 8;
    }
    for t in t0..n {
        let mut a = out[t];
        for j in 0..k {
            a = w[j].mul_add(xpad[t + j], a);
        }
        out[t] = a;
    }
}

/// `dw[j] += sum_t g[t] * xpad[t + j]` (the weight gradient of [`corr_row`]), summed over `t`
/// in order. With `K` known the `K` accumulators live in registers.
#[inline(always)]
pub(super) fn corr_wgrad_row<const K: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if K > 0 && dw.len() >= K && xpad.len() + 1 >= g.len() + K && simd::avx2() {
            // SAFETY: the features are present and the lengths were checked just above.
            unsafe {
                match K {
                    64 => return avx::wgrad_row::<8>(g, xpad, &mut dw[..64]),
                    32 => return avx::wgrad_row::<4>(g, xpad, &mut dw[..32]),
                    16 => return avx::wgrad_row::<2>(g, xpad, &mut dw[..16]),
                    _ => {}
                }
            }
        }
    }
    corr_wgrad_row_scalar::<K>(g, xpad, dw)
}

#[inline(always)]
fn corr_wgrad_row_scalar<const K: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
    if K > 0 {
        let xpad = &xpad[..g.len() + K - 1];
        let mut acc = [0f32; K];
        acc.copy_from_slice(&dw[..K]);
        for (t, &gt) in g.iter().enumerate() {
            let xs: &[f32; K] = xpad[t..t + K].try_into().unwrap();
            for j in 0..K {
                acc[j] = gt.mul_add(xs[j], acc[j]);
            }
        }
        dw[..K].copy_from_slice(&acc);
    } else {
        let k = dw.len();
        for (t, &gt) in g.iter().enumerate() {
            let xs = &xpad[t..t + k];
            for j in 0..k {
                dw[j] = gt.mul_add(xs[j], dw[j]);
            }
        }
    }
}

/// AVX2 + FMA versions of the row kernels (the two-filter ones also with AVX-512, generated
/// from the same body). Each vector lane does exactly the fused multiply-adds of the scalar
/// code in the same order, so the results are bit-identical to it.
#[cfg(target_arch = "x86_64")]
pub(super) mod avx {
    use std::arch::x86_64::*;

    /// See `corr_row`. Caller: `xpad.len() >= out.len() + w.len() - 1`, `w` non-empty.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn corr_row(xpad: &[f32], w: &[f32], out: &mut [f32]) {
        let (k, n) = (w.len(), out.len());
        let (xp, wp, op) = (xpad.as_ptr(), w.as_ptr(), out.as_mut_ptr());
        let mut t0 = 0;
        unsafe {
            while t0 + 32 <= n {
                let mut a0 = _mm256_loadu_ps(op.add(t0));
                let mut a1 = _mm256_loadu_ps(op.add(t0 + 8));
                let mut a2 = _mm256_loadu_ps(op.add(t0 + 16));
                let mut a3 = _mm256_loadu_ps(op.add(t0 + 24));
                for j in 0..k {
                    let wv = _mm256_set1_ps(*wp.add(j));
                    let p = xp.add(t0 + j);
                    a0 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p), a0);
                    a1 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(8)), a1);
                    a2 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(16)), a2);
                    a3 = _mm256_fmadd_ps(wv, _mm256_loadu_ps(p.add(24)), a3);
                }
                _mm256_storeu_ps(op.add(t0), a0);
                _mm256_storeu_ps(op.add(t0 + 8), a1);
                _mm256_storeu_ps(op.add(t0 + 16), a2);
                _mm256_storeu_ps(op.add(t0 + 24), a3);
                t0 += 32;
            }
            while t0 + 8 <= n {
                let mut a0 = _mm256_loadu_ps(op.add(t0));
                for j in 0..k {
                    a0 = _mm256_fmadd_ps(_mm256_set1_ps(*wp.add(j)), _mm256_loadu_ps(xp.add(t0 + j)), a0);
                }
                _mm256_storeu_ps(op.add(t0), a0);
                t0 += 8;
            }
            for t in t0..n {
                let mut a = *op.add(t);
                for j in 0..k {
                    a = (*wp.add(j)).mul_add(*xp.add(t + j), a);
                }
                *op.add(t) = a;
            }
        }
    }

    /// Defines the two-filter kernels at one vector width, both from the one body below for
    /// every width: `$corr`, two filters over one input row (like two calls of `corr_row`,
    /// sharing the loads; blocks of 4 vectors of outputs, the rest of the row by `$tail`), and
    /// `$wgrad`, the weight gradients of two filters over one input row (taps in groups of 4
    /// vectors, each tap summed over `t` in order as in `wgrad_row`). Each output lane is its
    /// own chain of fused multiply-adds, in the order of the scalar code, whatever the width:
    /// every width gives the same bits.
    ///
    /// `$v` is the vector type, `$l` its lane count (f32), `$feat` the target features, then
    /// the intrinsics of that width; `$tail` is called with the tail of the row as
    /// `$tail(xpad, wa, wb, oa, ob)`.
    macro_rules! two_filter_kernels {
        (
            vector: $v:ty,
            lanes: $l:literal,
            features: $feat:literal,
            loadu: $loadu:ident,
            storeu: $storeu:ident,
            set1: $set1:ident,
            fmadd: $fmadd:ident,
            setzero: $setzero:ident,
            $(#[$corr_doc:meta])*
            corr: $corr:ident,
            tail: $tail:ident,
            $(#[$wgrad_doc:meta])*
            wgrad: $wgrad:ident $(,)?
        ) => {
            $(#[$corr_doc])*
            #[target_feature(enable = $feat)]
            unsafe fn $corr(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
                const BLOCK: usize = 4 * $l;
                let (k, n) = (wa.len().min(wb.len()), oa.len().min(ob.len()));
                let (xp, pa, pb) = (xpad.as_ptr(), oa.as_mut_ptr(), ob.as_mut_ptr());
                let mut t0 = 0;
                unsafe {
                    while t0 + BLOCK <= n {
                        let mut a: [$v; 4] = [$setzero(); 4];
                        let mut b: [$v; 4] = [$setzero(); 4];
                        for q in 0..4 {
                            a[q] = $loadu(pa.add(t0 + $l * q));
                            b[q] = $loadu(pb.add(t0 + $l * q));
                        }
                        for j in 0..k {
                            let wva = $set1(*wa.get_unchecked(j));
                            let wvb = $set1(*wb.get_unchecked(j));
                            let p = xp.add(t0 + j);
                            for q in 0..4 {
                                let x = $loadu(p.add($l * q));
                                a[q] = $fmadd(wva, x, a[q]);
                                b[q] = $fmadd(wvb, x, b[q]);
                            }
                        }
                        for q in 0..4 {
                            $storeu(pa.add(t0 + $l * q), a[q]);
                            $storeu(pb.add(t0 + $l * q), b[q]);
                        }
                        t0 += BLOCK;
                    }
                }
                if t0 < n {
                    // The tail (t not a multiple of the block) by `$tail`, same sums per output.
                    unsafe { $tail(&xpad[t0..], &wa[..k], &wb[..k], &mut oa[t0..n], &mut ob[t0..n]) };
                }
            }

            $(#[$wgrad_doc])*
            #[target_feature(enable = $feat)]
            unsafe fn $wgrad<const K: usize>(ga: &[f32], gb: &[f32], xpad: &[f32], dwa: &mut [f32], dwb: &mut [f32]) {
                const BLOCK: usize = 4 * $l;
                let n = ga.len().min(gb.len());
                let (xp, pa, pb) = (xpad.as_ptr(), dwa.as_mut_ptr(), dwb.as_mut_ptr());
                unsafe {
                    for h0 in (0..K).step_by(BLOCK) {
                        let mut a: [$v; 4] = [$setzero(); 4];
                        let mut b: [$v; 4] = [$setzero(); 4];
                        for q in 0..4 {
                            a[q] = $loadu(pa.add(h0 + $l * q));
                            b[q] = $loadu(pb.add(h0 + $l * q));
                        }
                        for t in 0..n {
                            let gva = $set1(*ga.get_unchecked(t));
                            let gvb = $set1(*gb.get_unchecked(t));
                            let p = xp.add(t + h0);
                            for q in 0..4 {
                                let x = $loadu(p.add($l * q));
                                a[q] = $fmadd(gva, x, a[q]);
                                b[q] = $fmadd(gvb, x, b[q]);
                            }
                        }
                        for q in 0..4 {
                            $storeu(pa.add(h0 + $l * q), a[q]);
                            $storeu(pb.add(h0 + $l * q), b[q]);
                        }
                    }
                }
            }
        };
    }

    /// The tail of the 256-bit `corr_row2`: the single-filter way, once per filter, same sums.
    /// Caller: as `corr_row2`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn corr_row_each(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
        unsafe {
            corr_row(xpad, wa, oa);
            corr_row(xpad, wb, ob);
        }
    }

    two_filter_kernels! {
        vector: __m256,
        lanes: 8,
        features: "avx2,fma",
        loadu: _mm256_loadu_ps,
        storeu: _mm256_storeu_ps,
        set1: _mm256_set1_ps,
        fmadd: _mm256_fmadd_ps,
        setzero: _mm256_setzero_ps,
        /// Two filters over one input row: like two calls of `corr_row`, sharing the loads
        /// (32 outputs per block; the tail by `corr_row`, one filter at a time).
        /// Caller: `wa.len() == wb.len() >= 1`, `xpad.len() >= out.len() + wa.len() - 1`, outputs
        /// of equal length.
        corr: corr_row2,
        tail: corr_row_each,
        /// Weight gradients of two filters over one input row, K a multiple of 32: taps in
        /// groups of 32 (4 x 2 vector accumulators), each tap summed over `t` in order as in
        /// `wgrad_row`. Caller: `xpad.len() >= ga.len() + K - 1`, `gb.len() == ga.len()`, `dwa`
        /// and `dwb` K long.
        wgrad: wgrad_row2,
    }

    /// `corr_row2` with 512-bit vectors where the CPU has them and the row is long enough.
    /// Caller: as `corr_row2`, with AVX2 + FMA present.
    pub(in crate::ops) unsafe fn corr_row2_any(xpad: &[f32], wa: &[f32], wb: &[f32], oa: &mut [f32], ob: &mut [f32]) {
        unsafe {
            if oa.len() >= 64 && simd::avx512() {
                corr_row2_512(xpad, wa, wb, oa, ob)
            } else {
                corr_row2(xpad, wa, wb, oa, ob)
            }
        }
    }

    /// `wgrad_row2` with 512-bit vectors where the CPU has them and K is a multiple of 64.
    pub(in crate::ops) unsafe fn wgrad_row2_any<const K: usize>(
        ga: &[f32],
        gb: &[f32],
        xpad: &[f32],
        dwa: &mut [f32],
        dwb: &mut [f32],
    ) {
        unsafe {
            if K.is_multiple_of(64) && simd::avx512() {
                wgrad_row2_512::<K>(ga, gb, xpad, dwa, dwb)
            } else {
                wgrad_row2::<K>(ga, gb, xpad, dwa, dwb)
            }
        }
    }

    two_filter_kernels! {
        vector: __m512,
        lanes: 16,
        features: "avx512f,avx2,fma",
        loadu: _mm512_loadu_ps,
        storeu: _mm512_storeu_ps,
        set1: _mm512_set1_ps,
        fmadd: _mm512_fmadd_ps,
        setzero: _mm512_setzero_ps,
        /// `corr_row2` with 512-bit vectors (64 outputs per block); the tail the 256-bit way.
        /// Same fused multiply-adds per output in the same order, so the same bits.
        corr: corr_row2_512,
        tail: corr_row2,
        /// `wgrad_row2` with 512-bit vectors, K a multiple of 64 (taps in groups of 64).
        wgrad: wgrad_row2_512,
    }

    /// See `corr_wgrad_row`, for K = 8 * Q. Caller: `xpad.len() >= g.len() + 8 Q - 1`,
    /// `dw.len() == 8 Q`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn wgrad_row<const Q: usize>(g: &[f32], xpad: &[f32], dw: &mut [f32]) {
        let (xp, dp) = (xpad.as_ptr(), dw.as_mut_ptr());
        unsafe {
            let mut acc = [_mm256_setzero_ps(); Q];
            for (q, a) in acc.iter_mut().enumerate() {
                *a = _mm256_loadu_ps(dp.add(8 * q));
            }
            for (t, &gt) in g.iter().enumerate() {
                let gv = _mm256_set1_ps(gt);
                let p = xp.add(t);
                for (q, a) in acc.iter_mut().enumerate() {
                    *a = _mm256_fmadd_ps(gv, _mm256_loadu_ps(p.add(8 * q)), *a);
                }
            }
            for (q, a) in acc.iter().enumerate() {
                _mm256_storeu_ps(dp.add(8 * q), *a);
            }
        }
    }

    /// The 512-bit kernels run only where the CPU has AVX-512. Their body is the macro's, so
    /// it is checked here at their width, 16 lanes, on any AVX2 machine: each 16-lane vector
    /// is two 256-bit ones, and every output must have the scalar kernels' bits.
    #[cfg(test)]
    mod sixteen_lanes {
        use super::super::{corr_row_scalar, corr_wgrad_row_scalar};
        use super::*;
        use rand::{RngExt, SeedableRng};
        use rand_chacha::ChaCha8Rng;

        #[derive(Clone, Copy)]
        struct Pair([__m256; 2]);

        #[target_feature(enable = "avx2,fma")]
        unsafe fn loadu(p: *const f32) -> Pair {
            unsafe { Pair([_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))]) }
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn storeu(p: *mut f32, v: Pair) {
            unsafe {
                _mm256_storeu_ps(p, v.0[0]);
                _mm256_storeu_ps(p.add(8), v.0[1]);
            }
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn set1(x: f32) -> Pair {
            Pair([_mm256_set1_ps(x), _mm256_set1_ps(x)])
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn fmadd(a: Pair, b: Pair, c: Pair) -> Pair {
            Pair([_mm256_fmadd_ps(a.0[0], b.0[0], c.0[0]), _mm256_fmadd_ps(a.0[1], b.0[1], c.0[1])])
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn setzero() -> Pair {
            Pair([_mm256_setzero_ps(), _mm256_setzero_ps()])
        }

        two_filter_kernels! {
            vector: Pair,
            lanes: 16,
            features: "avx2,fma",
            loadu: loadu,
            storeu: storeu,
            set1: set1,
            fmadd: fmadd,
            setzero: setzero,
            corr: corr_row2_16,
            tail: corr_row2,
            wgrad: wgrad_row2_16,
        }

        fn values(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
            (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
        }

        fn bits(v: &[f32]) -> Vec<u32> {
            v.iter().map(|x| x.to_bits()).collect()
        }

        #[test]
        fn the_512_bit_correlation_body_gives_the_scalar_bits_at_every_row_length() {
            if !simd::avx2() {
                return;
            }
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            for k in [64, 32, 16, 7, 1] {
                for n in [1, 8, 31, 32, 33, 63, 64, 65, 100, 127, 128, 129, 200, 256, 301] {
                    let xpad = values(&mut rng, n + k - 1);
                    let (wa, wb) = (values(&mut rng, k), values(&mut rng, k));
                    let (oa, ob) = (values(&mut rng, n), values(&mut rng, n));
                    let (mut want_a, mut want_b) = (oa.clone(), ob.clone());
                    corr_row_scalar::<0>(&xpad, &wa, &mut want_a);
                    corr_row_scalar::<0>(&xpad, &wb, &mut want_b);
                    let (mut got_a, mut got_b) = (oa, ob);
                    // SAFETY: AVX2 + FMA are present and the lengths are the kernel's contract.
                    unsafe { corr_row2_16(&xpad, &wa, &wb, &mut got_a, &mut got_b) };
                    assert_eq!(bits(&got_a), bits(&want_a), "first filter, {k} taps, {n} outputs");
                    assert_eq!(bits(&got_b), bits(&want_b), "second filter, {k} taps, {n} outputs");
                }
            }
        }

        fn check_weight_gradient<const K: usize>(rng: &mut ChaCha8Rng, n: usize) {
            let xpad = values(rng, n + K - 1);
            let (ga, gb) = (values(rng, n), values(rng, n));
            let (da, db) = (values(rng, K), values(rng, K));
            let (mut want_a, mut want_b) = (da.clone(), db.clone());
            corr_wgrad_row_scalar::<K>(&ga, &xpad, &mut want_a);
            corr_wgrad_row_scalar::<K>(&gb, &xpad, &mut want_b);
            let (mut got_a, mut got_b) = (da, db);
            // SAFETY: AVX2 + FMA are present and the lengths are the kernel's contract.
            unsafe { wgrad_row2_16::<K>(&ga, &gb, &xpad, &mut got_a, &mut got_b) };
            assert_eq!(bits(&got_a), bits(&want_a), "first filter, {K} taps, {n} steps");
            assert_eq!(bits(&got_b), bits(&want_b), "second filter, {K} taps, {n} steps");
        }

        #[test]
        fn the_512_bit_weight_gradient_body_gives_the_scalar_bits() {
            if !simd::avx2() {
                return;
            }
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            for n in [1, 5, 64, 100, 128, 301] {
                check_weight_gradient::<64>(&mut rng, n);
                check_weight_gradient::<128>(&mut rng, n);
            }
        }
    }
}

/// `y[t] += a * x[t]`.
#[inline(always)]
pub(super) fn axpy(a: f32, x: &[f32], y: &mut [f32]) {
    for (yv, &xv) in y.iter_mut().zip(x) {
        *yv = a.mul_add(xv, *yv);
    }
}

/// `sum_t a[t] * b[t]` with eight lane accumulators (fixed order: lanes, then the lanes added
/// left to right, then the tail).
#[inline(always)]
pub(super) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 8];
    let chunks = n / 8;
    for i in 0..chunks {
        let av: &[f32; 8] = a[i * 8..i * 8 + 8].try_into().unwrap();
        let bv: &[f32; 8] = b[i * 8..i * 8 + 8].try_into().unwrap();
        for l in 0..8 {
            acc[l] = av[l].mul_add(bv[l], acc[l]);
        }
    }
    let mut s = ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
    for i in chunks * 8..n {
        s = a[i].mul_add(b[i], s);
    }
    s
}
