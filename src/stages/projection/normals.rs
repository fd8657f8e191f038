//! Surface normals from the filled range image (`Dataset_semanticKITTI.calculate_normal`, reference §2.3):
//! Prewitt derivatives (/6, `BORDER_REFLECT_101`), the Rφ·Rθ rotation, L∞ normalisation, the
//! (n1, −n2, n0) order, masked. Computed in f64 as the reference does; the result is cast to f32.

/// OpenCV `BORDER_REFLECT_101` index (`gfedcb|abcdefgh|gfedcba`); a length-1 axis maps everything to 0.
#[inline]
pub fn reflect101(i: isize, len: usize) -> usize {
    if len == 1 {
        return 0;
    }
    let n = len as isize;
    let period = 2 * n - 2;
    let mut j = i.rem_euclid(period);
    if j >= n {
        j = period - j;
    }
    j as usize
}

/// Pixel-centre angles: `θ_j = π·(2(j+0.5)/W − 1)` per column, `φ_i = (1 − (i+0.5)/H)·FOV − |fov_down|` per row.
pub fn pixel_angles(
    height: usize,
    width: usize,
    fov: f64,
    fov_down_abs: f64,
) -> (Vec<f64>, Vec<f64>) {
    let theta = (0..width)
        .map(|j| std::f64::consts::PI * (2.0 * (j as f64 + 0.5) / width as f64 - 1.0))
        .collect();
    let phi = (0..height)
        .map(|i| (1.0 - (i as f64 + 0.5) / height as f64) * fov - fov_down_abs)
        .collect();
    (theta, phi)
}

/// The three normal channels (ch5, ch6, ch7) = (n1, −n2, n0)·mask for a filled range map `r` (f64, H×W).
pub fn normals(
    r: &[f64],
    mask: &[bool],
    height: usize,
    width: usize,
    fov: f64,
    fov_down_abs: f64,
) -> [Vec<f32>; 3] {
    use rayon::prelude::*;
    let (h, w) = (height, width);
    let (theta, phi) = pixel_angles(h, w, fov, fov_down_abs);
    let theta_sc: Vec<(f64, f64)> = theta.iter().map(|t| t.sin_cos()).collect();
    let at = |y: isize, x: isize| r[reflect101(y, h) * w + reflect101(x, w)];
    let mut out = [
        vec![0.0f32; h * w],
        vec![0.0f32; h * w],
        vec![0.0f32; h * w],
    ];
    let d_phi = fov / h as f64;
    let d_theta = 2.0 * std::f64::consts::PI / w as f64;
    let [o0, o1, o2] = &mut out;
    // Rows in parallel: each pixel is computed exactly as a serial pass would.
    let rows = o0
        .par_chunks_mut(w)
        .zip(o1.par_chunks_mut(w))
        .zip(o2.par_chunks_mut(w));
    rows.enumerate().for_each(|(y, ((r0, r1), r2))| {
        let (sp, cp) = phi[y].sin_cos();
        let yi = y as isize;
        for (x, &(st, ct)) in theta_sc.iter().enumerate() {
            let p = y * w + x;
            let xi = x as isize;
            // cv2.filter2D sums the non-zero taps in row-major kernel order.
            let mut px = 0.0f64;
            for dx in -1..=1 {
                px += -at(yi - 1, xi + dx);
            }
            for dx in -1..=1 {
                px += at(yi + 1, xi + dx);
            }
            let mut py = 0.0f64;
            for dy in -1..=1 {
                py += -at(yi + dy, xi - 1);
                py += at(yi + dy, xi + 1);
            }
            let r_phi = px / 6.0 / d_phi;
            let r_theta = py / 6.0 / d_theta;
            let rr = r[p];
            let b = r_theta / (rr * cp);
            let c = r_phi / rr;
            let u0 = cp - sp * c;
            let u1 = b;
            let u2 = sp + cp * c;
            let n0 = ct * u0 - st * u1;
            let n1 = st * u0 + ct * u1;
            let n2 = u2;
            let m = n0.abs().max(n1.abs()).max(n2.abs());
            // Multiplied by the mask like the reference (so masked pixels carry its signed zeros); a
            // degenerate pixel (range map without any seed) gives 0 instead of NaN.
            let mk = if mask[p] { 1.0 } else { 0.0 };
            let finite = |v: f64| if v.is_finite() { v as f32 } else { 0.0 };
            r0[x] = finite(n1 / m * mk);
            r1[x] = finite(-n2 / m * mk);
            r2[x] = finite(n0 / m * mk);
        }
    });
    out
}
