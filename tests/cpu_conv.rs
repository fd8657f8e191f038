//! The CPU reference convolution (shifted-GEMM 3×3, banded 1×1, im2col 1×1/2) against a direct
//! seven-loop convolution written out here, on odd sizes, and the bilinear upsampling against values
//! derived by hand.

use fidnet::cpu::conv::{conv2d, upsample_bilinear_align_corners, ConvShape};
use fidnet::model::random::Rng;

/// The seven loops, in f64, with the output size worked out here from padding (k − 1) / 2.
fn direct(x: &[f32], shape: &ConvShape, wt: &[f32], b: &[f32]) -> (Vec<f32>, usize, usize) {
    let ConvShape {
        cin,
        cout,
        kernel: k,
        stride: s,
        in_h: h,
        in_w: w,
    } = *shape;
    let pad = (k as isize - 1) / 2;
    let out = |n: usize| (n + 2 * pad as usize - k) / s + 1;
    let (oh, ow) = (out(h), out(w));
    let mut out = vec![0.0f64; cout * oh * ow];
    for o in 0..cout {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut acc = b[o] as f64;
                for i in 0..cin {
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * s) as isize + ky as isize - pad;
                            let ix = (ox * s) as isize + kx as isize - pad;
                            if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                acc += wt[((o * cin + i) * k + ky) * k + kx] as f64
                                    * x[(i * h + iy as usize) * w + ix as usize] as f64;
                            }
                        }
                    }
                }
                out[(o * oh + oy) * ow + ox] = acc;
            }
        }
    }
    (out.into_iter().map(|v| v as f32).collect(), oh, ow)
}

#[test]
fn conv2d_matches_a_direct_convolution() {
    let mut rng = Rng::new(5);
    for &(cin, cout, h, w, k, s) in &[
        (3, 5, 7, 13, 3, 1),
        (6, 4, 9, 33, 3, 2),
        (13, 7, 8, 8, 1, 1),
        (5, 20, 7, 9, 1, 2),
        (16, 8, 1, 1, 3, 1),
        (4, 4, 2, 3, 3, 2),
    ] {
        let x: Vec<f32> = (0..cin * h * w).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let wt: Vec<f32> = (0..cout * cin * k * k)
            .map(|_| rng.uniform(-1.0, 1.0))
            .collect();
        let b: Vec<f32> = (0..cout).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let shape = ConvShape {
            cin,
            cout,
            kernel: k,
            stride: s,
            in_h: h,
            in_w: w,
        };
        let (y, oh, ow) = conv2d(&x, &shape, &wt, Some(&b));
        let (r, rh, rw) = direct(&x, &shape, &wt, &b);
        assert_eq!((oh, ow), (rh, rw));
        assert_eq!(y.len(), r.len());
        let err = y
            .iter()
            .zip(&r)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-5, "cin {cin} cout {cout} {h}×{w} k{k} s{s}: {err}");
    }
}

#[test]
fn bilinear_align_corners_by_hand() {
    // 1 channel, 2×2 → 3×3: corners copy, edge midpoints average two, the centre averages four.
    let x = [0.0f32, 2.0, 4.0, 8.0];
    let y = upsample_bilinear_align_corners(&x, 1, 2, 2, 3, 3);
    assert_eq!(y, vec![0.0, 1.0, 2.0, 2.0, 3.5, 5.0, 4.0, 6.0, 8.0]);
}
