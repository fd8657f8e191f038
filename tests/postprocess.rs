//! Post-processing (docs/reference.md §6): hand-made NLA and KNN cases worked out by hand, then the GPU
//! kernels against the CPU reference on the real sample frame (synthetic and random-network predictions).

mod common;

use std::time::Instant;

use fidnet::gpu::frame::postprocess::{run_on_gpu, GpuPostProcess, PostBuffers, PostCall};
use fidnet::gpu::GpuContext;
use fidnet::stages::postprocess::{
    assign, knn, nla, none, range_x80, KnnParams, PostInput, PostProcess, SEMANTIC_KITTI_CLASSES,
};
use fidnet::stages::projection::{Projection, NOT_PROJECTED};
use wgpu::util::DeviceExt;

const C: usize = SEMANTIC_KITTI_CLASSES;

/// A hand-made frame: an H×W range image, a prediction, points `(row, col, depth)` and the label each
/// point must get.
struct Case {
    name: &'static str,
    post: PostProcess,
    h: usize,
    w: usize,
    range: Vec<f32>,
    pred: Vec<u32>,
    points: Vec<(u32, u32, f32)>,
    want: Vec<u32>,
}

impl Case {
    fn new(
        name: &'static str,
        post: PostProcess,
        h: usize,
        w: usize,
        fill: f32,
        label: u32,
    ) -> Case {
        Case {
            name,
            post,
            h,
            w,
            range: vec![fill; h * w],
            pred: vec![label; h * w],
            points: vec![],
            want: vec![],
        }
    }
    fn pixel(&mut self, y: usize, x: usize, r: f32, label: u32) -> &mut Self {
        self.range[y * self.w + x] = r;
        self.pred[y * self.w + x] = label;
        self
    }
    /// Adds a point that must get `want`.
    fn point(&mut self, y: u32, x: u32, r: f32, want: u32) -> &mut Self {
        self.points.push((y, x, r));
        self.want.push(want);
        self
    }
    fn columns(&self) -> (Vec<u32>, Vec<u32>, Vec<f32>) {
        (
            self.points.iter().map(|p| p.1).collect(),
            self.points.iter().map(|p| p.0).collect(),
            self.points.iter().map(|p| p.2).collect(),
        )
    }
}

fn knn_default() -> PostProcess {
    PostProcess::Knn(KnnParams::default())
}

/// The next f32 up (positive values).
fn up(v: f32, n: u32) -> f32 {
    f32::from_bits(v.to_bits() + n)
}

fn cases() -> Vec<Case> {
    let mut out = vec![];

    // NLA, occlusion. Centre pixel (3,3) holds the winner at 10 m (label 1); its right neighbour (3,4),
    // k = 5·2 + 3 = 13, is at 20 m (label 2); everything else at 30 m (label 3). All three survive the
    // ×80 round trip exactly (10/80 = 0.125, 20/80 = 0.25, 30/80 = 0.375).
    //  * the winner (depth 10 = proj_range) keeps its pixel's label 1 (shortcut);
    //  * an occluded point at 19 m: |10−19| = 9, |20−19| = 1, |30−19| = 11 → the neighbour's label 2;
    //  * an occluded point at 26 m: |20−26| = 6 > |30−26| = 4 → label 3 from the first 30-m candidate;
    //  * an occluded point at 11 m: the centre (|10−11| = 1) beats everything → label 1.
    let mut c = Case::new("nla occlusion", PostProcess::Nla, 7, 7, 30.0, 3);
    c.pixel(3, 3, 10.0, 1).pixel(3, 4, 20.0, 2);
    c.point(3, 3, 10.0, 1)
        .point(3, 3, 19.0, 2)
        .point(3, 3, 26.0, 3)
        .point(3, 3, 11.0, 1);
    out.push(c);

    // NLA, shortcut and first-index ties. As above, plus (2,2) — k = 5·1 + 1 = 6, before the centre's
    // k = 12 — also at 10 m but with label 4.
    //  * the winner and an exact-depth duplicate (10 == proj_range) take the shortcut → label 1, although
    //    the argmin alone would pick k = 6 (distance 0 there too, and it comes first);
    //  * an occluded point at 10.5 m is 0.5 from both k = 6 and k = 12 → the first, k = 6 → label 4.
    let mut c = Case::new("nla shortcut and ties", PostProcess::Nla, 7, 7, 30.0, 3);
    c.pixel(3, 3, 10.0, 1).pixel(2, 2, 10.0, 4);
    c.point(3, 3, 10.0, 1)
        .point(3, 3, 10.0, 1)
        .point(3, 3, 10.5, 4);
    out.push(c);

    // NLA, corner, padding and empty pixels. Pixel (0,0) holds the winner at 5 m (label 7); (0,1) and
    // (1,0) are empty (range −1) with a predicted label 9; the rest at 50 m (label 3). Out-of-image
    // candidates (k = 0…11 except 8, 9, 13, 14…) are range 0, label 0. An occluded point at 6 m:
    // padding 6, empty |−1−6| = 7, centre 1, far 44 → the centre's 7. Padding (k = 0 comes first) and
    // empty pixels can never win, since the winner is closer than the point: u − r_c < u < u + 1.
    // A point at 45 m still prefers the 50-m pixels (5) over padding (45) → label 3. The same at the
    // opposite corner (6,6).
    let mut c = Case::new("nla corner and padding", PostProcess::Nla, 7, 7, 50.0, 3);
    c.pixel(0, 0, 5.0, 7)
        .pixel(0, 1, -1.0, 9)
        .pixel(1, 0, -1.0, 9)
        .pixel(6, 6, 5.0, 8)
        .pixel(6, 5, -1.0, 9)
        .pixel(5, 6, -1.0, 9);
    c.point(0, 0, 6.0, 7)
        .point(0, 0, 45.0, 3)
        .point(6, 6, 6.0, 8)
        .point(6, 6, 5.0, 8);
    out.push(c);

    // NLA compares against the ×80 round-tripped image. X is a depth with f32(f32(X/80)·80) = X − 1 ulp;
    // the centre (k = 12, label 1) is at X, the right neighbour (k = 13, label 2) at X + 8 ulp, and an
    // occluded point at X + 4 ulp. On the original image both are 4 ulp away and the centre (first)
    // would win; on the ×80 image the centre is 5 ulp away → the neighbour's label 2.
    let x = (0..1_000_000u32)
        .map(|i| up(12.0, i))
        .find(|&x| {
            range_x80(x) == f32::from_bits(x.to_bits() - 1) && range_x80(up(x, 8)) == up(x, 8)
        })
        .expect("a depth that the ×80 round trip lowers");
    let mut c = Case::new("nla uses the x80 image", PostProcess::Nla, 5, 5, 60.0, 3);
    c.pixel(2, 2, x, 1).pixel(2, 3, up(x, 8), 2);
    c.point(2, 2, x, 1).point(2, 2, up(x, 4), 2);
    out.push(c);

    // Points left out get 0 under every method.
    for post in [PostProcess::None, PostProcess::Nla, knn_default()] {
        let mut c = Case::new("not projected", post, 3, 3, 10.0, 5);
        c.points.push((NOT_PROJECTED, NOT_PROJECTED, 0.0));
        c.want.push(0);
        c.point(1, 1, 10.0, 5);
        out.push(c);
    }

    // None: the pixel's label, also for occluded points.
    let mut c = Case::new("none", PostProcess::None, 5, 5, 30.0, 3);
    c.pixel(2, 2, 10.0, 1).pixel(2, 3, 20.0, 2);
    c.point(2, 2, 10.0, 1).point(2, 2, 19.0, 1);
    out.push(c);

    // KNN (k = 5, 5×5, σ = 1, cutoff 1). 1 − G: inner ring (k = 7, 11, 13, 17) .90168, diagonals
    // .940366, centre .837897. Point at (3,3), depth 10 (the centre's distance is always 0).
    //
    // Cutoff: (3,2) [k = 11] at 10.5 m label 3 and (2,3) [k = 7] at 10.5 m label 4 (d = .45); everything
    // else at 20 m label 2 (d ≥ 10·.90168 = 9.0 > 1). Centre label 9. Chosen: centre, k = 7, 11, then the
    // remaining inner ring k = 13, 17 (d 9.0). With the cutoff those two vote invalid → 9, 3, 4 one vote
    // each → the lowest, 3. Without the cutoff (cutoff = 0 disables it) class 2 gets two votes → 2.
    for (cutoff, want) in [(1.0, 3), (0.0, 2)] {
        let p = KnnParams {
            cutoff,
            ..Default::default()
        };
        let mut c = Case::new("knn cutoff", PostProcess::Knn(p), 7, 7, 20.0, 2);
        c.pixel(3, 3, 10.0, 9)
            .pixel(3, 2, 10.5, 3)
            .pixel(2, 3, 10.5, 4);
        c.point(3, 3, 10.0, want);
        out.push(c);
    }

    // Never 0: the pixel's label is 0 and every neighbour is far (invalid) → votes 0:1, invalid:4 → 1.
    // Same when all neighbours are near but labelled 0.
    let mut c = Case::new("knn never 0 (far)", knn_default(), 7, 7, 40.0, 6);
    c.pixel(3, 3, 10.0, 0);
    c.point(3, 3, 10.0, 1);
    out.push(c);
    let mut c = Case::new("knn never 0 (zeros)", knn_default(), 7, 7, 10.2, 0);
    c.point(3, 3, 10.0, 1);
    out.push(c);

    // Vote ties → the lowest class: centre 7, inner ring k = 7, 11, 13, 17 at 10.1 m labelled 7, 4, 4, 9
    // (d = .09; all other pixels at 30 m). Votes 7:2, 4:2, 9:1 → 4.
    let mut c = Case::new("knn vote tie", knn_default(), 7, 7, 30.0, 12);
    c.pixel(3, 3, 10.0, 7)
        .pixel(2, 3, 10.1, 7)
        .pixel(3, 2, 10.1, 4)
        .pixel(3, 4, 10.1, 4)
        .pixel(4, 3, 10.1, 9);
    c.point(3, 3, 10.0, 4);
    out.push(c);

    // The k smallest are chosen: all 24 neighbours are near (< cutoff) with label 12, except the four
    // with the smallest weighted distance: (1,1), (1,5), (5,1), (5,5) — the window's corners, weight
    // .997031 — at 10.01 m (d ≈ .00997) labelled 11, while the others are at 10.5 m (d ≥ .45). Centre 12.
    // Chosen: centre + the four corners → 11:4, 12:1 → 11 (all 25 would make 12 win).
    let mut c = Case::new("knn k smallest", knn_default(), 7, 7, 10.5, 12);
    c.pixel(3, 3, 10.0, 12);
    for (y, x) in [(1, 1), (1, 5), (5, 1), (5, 5)] {
        c.pixel(y, x, 10.01, 11);
    }
    c.point(3, 3, 10.0, 11);
    out.push(c);

    // Equal distances → lower window index (the tie rule): every neighbour is empty (+inf). Without a
    // cutoff the centre and the first four window cells k = 0, 1, 2, 3 (labels 13) vote, not the others
    // (label 14): 13:4 + centre 14 → 13. With the cutoff all four vote invalid → the centre's 14.
    for (cutoff, want) in [(0.0, 13), (1.0, 14)] {
        let p = KnnParams {
            cutoff,
            ..Default::default()
        };
        let mut c = Case::new("knn inf ties", PostProcess::Knn(p), 7, 7, -1.0, 14);
        c.pixel(3, 3, 10.0, 14);
        for x in 1..5 {
            c.pixel(1, x, -1.0, 13);
        }
        c.point(3, 3, 10.0, want);
        out.push(c);
    }

    // Corner with padding: padding candidates are range 0 (not empty), so with a 10-m point they are
    // 10·(1 − G) away — beyond the cutoff → invalid. Pixel (0,0) label 5 at 10 m, its in-image
    // neighbours near (10.2 m, label 5 for (0,1), 6 elsewhere). Chosen: centre d 0, then (0,1) k = 13 and
    // (1,0) k = 17 (d .18), then (1,1) k = 18 (.19), then (0,2) k = 14 (.196): 5, 5, 6, 6, 6 → 6.
    let mut c = Case::new("knn corner", knn_default(), 6, 6, 10.2, 6);
    c.pixel(0, 0, 10.0, 5).pixel(0, 1, 10.2, 5);
    c.point(0, 0, 10.0, 6);
    out.push(c);

    out
}

fn hand_made_cases_cpu() {
    for c in cases() {
        let (px, py, u) = c.columns();
        let input = PostInput::new(c.h, c.w, &c.range, &px, &py, &u).expect("consistent case");
        let got = assign(&c.post, &input, &c.pred, C);
        assert_eq!(got, c.want, "{} ({})", c.name, c.post);
    }
}

/// Uploads a case and runs it through the buffer-level API (prepare / set_points / encode).
#[allow(clippy::too_many_arguments)]
fn gpu_labels(
    ctx: &GpuContext,
    post: &PostProcess,
    h: usize,
    w: usize,
    range: &[f32],
    pixel: &[u32],
    unproj: &[f32],
    pred: &[u32],
) -> Vec<u32> {
    let upload = |bytes: &[u8]| {
        ctx.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: None,
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE,
            })
    };
    let n = pixel.len();
    let (pb, ub, rb, qb) = (
        upload(bytemuck::cast_slice(pixel)),
        upload(bytemuck::cast_slice(unproj)),
        upload(bytemuck::cast_slice(range)),
        upload(bytemuck::cast_slice(pred)),
    );
    let out = ctx.storage_buffer("labels", 4 * n as u64, wgpu::BufferUsages::empty());
    let k = GpuPostProcess::new(ctx, post, h, w, C).unwrap();
    let call = k
        .prepare(ctx, &bufs([&pb, &ub, &rb, &qb, &out]), n)
        .unwrap();
    submit(ctx, &call);
    ctx.read_buffer(&out, 0, 4 * n as u64).unwrap()
}

/// Pixel, unproj_range, range, pred and out_labels, in that order.
fn bufs<'a>(
    [pixel, unproj_range, range, pred, out_labels]: [&'a wgpu::Buffer; 5],
) -> PostBuffers<'a> {
    PostBuffers {
        pixel,
        unproj_range,
        range,
        pred,
        out_labels,
    }
}

fn submit(ctx: &GpuContext, call: &PostCall) {
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        call.encode(&mut pass);
    }
    ctx.queue.submit(Some(enc.finish()));
}

fn pixels_of(w: usize, px: &[u32], py: &[u32]) -> Vec<u32> {
    px.iter()
        .zip(py)
        .map(|(&x, &y)| {
            if x == NOT_PROJECTED {
                u32::MAX
            } else {
                y * w as u32 + x
            }
        })
        .collect()
}

fn hand_made_cases_gpu(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    for c in cases() {
        let (px, py, u) = c.columns();
        let got = gpu_labels(
            ctx,
            &c.post,
            c.h,
            c.w,
            &c.range,
            &pixels_of(c.w, &px, &py),
            &u,
            &c.pred,
        );
        assert_eq!(got, c.want, "GPU: {} ({})", c.name, c.post);
    }
}

fn parsing_and_validation() {
    assert_eq!(PostProcess::default(), PostProcess::Nla);
    for (s, want) in [
        ("nla", PostProcess::Nla),
        ("NLA", PostProcess::Nla),
        ("none", PostProcess::None),
        ("knn", knn_default()),
        ("2", PostProcess::Nla),
        ("1", knn_default()),
        ("0", PostProcess::None),
    ] {
        let p: PostProcess = s.parse().unwrap();
        assert_eq!(p, want, "{s}");
        if !s.starts_with(|c: char| c.is_ascii_digit()) {
            assert_eq!(p.name(), s.to_ascii_lowercase());
            assert_eq!(p.to_string().parse::<PostProcess>().unwrap(), p);
        }
    }
    assert!(matches!(
        "crf".parse::<PostProcess>(),
        Err(fidnet::Error::InvalidSetting(_))
    ));
    let d = KnnParams::default();
    assert_eq!((d.k, d.search, d.sigma, d.cutoff), (5, 5, 1.0, 1.0));
    d.validate().unwrap();
    for bad in [
        KnnParams { search: 4, ..d },
        KnnParams { search: 0, ..d },
        KnnParams { k: 0, ..d },
        KnnParams { k: 26, ..d },
        KnnParams { sigma: 0.0, ..d },
        KnnParams {
            sigma: f32::NAN,
            ..d
        },
        KnnParams {
            cutoff: f32::INFINITY,
            ..d
        },
    ] {
        assert!(
            matches!(bad.validate(), Err(fidnet::Error::InvalidSetting(_))),
            "{bad:?}"
        );
    }
    KnnParams { k: 25, ..d }.validate().unwrap();
    KnnParams {
        k: 1,
        search: 1,
        ..d
    }
    .validate()
    .unwrap();
    // Inconsistent inputs are refused.
    assert!(PostInput::new(2, 2, &[0.0; 3], &[], &[], &[]).is_err());
    assert!(PostInput::new(2, 2, &[0.0; 4], &[2], &[0], &[1.0]).is_err());
    assert!(PostInput::new(2, 2, &[0.0; 4], &[1], &[1], &[]).is_err());
}

fn gpu_refuses_what_it_cannot_do(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let big = PostProcess::Knn(KnnParams {
        k: 65,
        search: 9,
        ..Default::default()
    });
    assert!(GpuPostProcess::new(ctx, &big, 4, 4, C).is_err());
    let bad = PostProcess::Knn(KnnParams {
        search: 2,
        ..Default::default()
    });
    assert!(GpuPostProcess::new(ctx, &bad, 4, 4, C).is_err());
    // Too small buffers, and a point count beyond the capacity.
    let k = GpuPostProcess::new(ctx, &PostProcess::Nla, 4, 4, C).unwrap();
    let buf = |size| ctx.storage_buffer("test", size, wgpu::BufferUsages::empty());
    let (small, img, out) = (buf(8), buf(64), buf(8));
    assert!(k
        .prepare(ctx, &bufs([&small, &small, &img, &img, &out]), 3)
        .is_err());
    assert!(k
        .prepare(ctx, &bufs([&small, &small, &small, &img, &out]), 2)
        .is_err());
    let call = k
        .prepare(ctx, &bufs([&small, &small, &img, &img, &out]), 2)
        .unwrap();
    assert!(call.set_points(&ctx.queue, 3).is_err());
    call.set_points(&ctx.queue, 1).unwrap();
}

/// A small xorshift for reproducible test data.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

/// The GPU's integer ×80 round trip equals the CPU's two f32 operations bit for bit: on the sample
/// frame's range image and on random finite values of either sign (|r| ≥ 2^-119, where it is exact).
fn gpu_x80_image_is_bit_exact(ctx: &GpuContext) {
    let _g = common::gpu_lock();
    let (proj, _) = sample();
    let (h, w) = (proj.height, proj.width);
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut images = vec![proj.range.clone()];
    let mut random = Vec::with_capacity(h * w);
    while random.len() < h * w {
        let v = f32::from_bits(rng.next() as u32);
        if v.is_finite() && (v.abs() >= f32::from_bits(8 << 23) || v == 0.0) {
            random.push(v);
        }
    }
    random[..6].copy_from_slice(&[-1.0, 0.0, -0.0, 1.0, f32::MAX, -f32::MAX]);
    images.push(random);
    // Depths of a typical scan: 0.5 … 120 m.
    images.push(
        (0..h * w)
            .map(|i| 0.5 + 119.5 * i as f32 / (h * w) as f32)
            .collect(),
    );
    let k = GpuPostProcess::new(ctx, &PostProcess::Nla, h, w, C).unwrap();
    for (n, img) in images.iter().enumerate() {
        let rb = ctx
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: None,
                contents: bytemuck::cast_slice(img),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let pred = ctx.storage_buffer("pred", 4 * (h * w) as u64, wgpu::BufferUsages::empty());
        let pts = ctx.storage_buffer("pts", 4, wgpu::BufferUsages::empty());
        let out = ctx.storage_buffer("out", 4, wgpu::BufferUsages::empty());
        let call = k
            .prepare(ctx, &bufs([&pts, &pts, &rb, &pred, &out]), 0)
            .unwrap();
        submit(ctx, &call);
        let got: Vec<f32> = ctx
            .read_buffer(call.range_x80().unwrap(), 0, 4 * (h * w) as u64)
            .unwrap();
        let mismatches = img
            .iter()
            .zip(&got)
            .filter(|(&r, g)| range_x80(r).to_bits() != g.to_bits())
            .count();
        let changed = img.iter().filter(|&&r| range_x80(r) != r).count();
        eprintln!(
            "x80 image {n}: {} values, {changed} differ from r, {mismatches} GPU mismatches",
            img.len()
        );
        assert_eq!(mismatches, 0, "image {n}");
    }
}

/// The sample frame and its sensor.
fn sample() -> (Projection, fidnet::sensor::Sensor) {
    let scan = fidnet::io::scan::read_scan(&common::sample_scan(), None).unwrap();
    let sensor = fidnet::sensor::Sensor::default();
    let proj = fidnet::stages::projection::project(&scan, &sensor).unwrap();
    assert_eq!(proj.px.len(), 124_668);
    assert_eq!(proj.stats.shared, 25_123);
    (proj, sensor)
}

/// A class per pixel that changes between neighbours: diagonal bands of width 5 plus a hash of (row, col).
fn synthetic_prediction(h: usize, w: usize) -> Vec<u32> {
    (0..h * w)
        .map(|p| {
            let (y, x) = ((p / w) as u32, (p % w) as u32);
            let hash = (y.wrapping_mul(73_856_093) ^ x.wrapping_mul(19_349_663)) >> 7;
            ((x + 2 * y) / 5 * 3 + hash % 4) % C as u32
        })
        .collect()
}

/// CPU vs GPU for every method on the sample frame with `pred`; plausibility of NLA.
fn compare_on_sample(ctx: &GpuContext, proj: &Projection, pred: &[u32], what: &str) {
    let input = PostInput::from(proj);
    let n = proj.px.len();
    let plain = none(&input, pred);
    let winner: Vec<bool> = (0..n)
        .map(|i| {
            input
                .pixel(i)
                .is_some_and(|p| proj.unproj_range[i] == proj.range[p])
        })
        .collect();
    let occluded = winner.iter().filter(|&&w| !w).count();
    for post in [PostProcess::None, PostProcess::Nla, knn_default()] {
        let t = Instant::now();
        let cpu = assign(&post, &input, pred, C);
        let cpu_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let gpu = run_on_gpu(ctx, &post, proj, pred, C).unwrap();
        let gpu_ms = t.elapsed().as_secs_f64() * 1e3;
        let agree = cpu.iter().zip(&gpu).filter(|(a, b)| a == b).count();
        let changed = cpu.iter().zip(&plain).filter(|(a, b)| a != b).count();
        eprintln!(
            "{what}, {post}: GPU = CPU for {agree}/{n} points; {changed} labels differ from none \
             (CPU {cpu_ms:.0} ms, GPU incl. upload {gpu_ms:.0} ms)"
        );
        assert_eq!(agree, n, "{what}, {post}");
        match post {
            PostProcess::Nla => {
                // Winners keep their pixel label; some occluded points take a neighbour's.
                for i in 0..n {
                    if winner[i] {
                        assert_eq!(cpu[i], plain[i], "{what}: winner {i} changed under NLA");
                    }
                }
                assert!(
                    changed > 0 && changed <= occluded,
                    "{what}: {changed} NLA changes"
                );
            }
            PostProcess::Knn(_) => {
                assert!(
                    (0..n).all(|i| cpu[i] != 0 || input.pixel(i).is_none()),
                    "KNN never outputs 0 for projected points"
                );
            }
            PostProcess::None => assert_eq!(changed, 0),
        }
    }
    eprintln!("{what}: {occluded} points differ in depth from their pixel's winner");
}

fn sample_frame_synthetic_prediction(ctx: &GpuContext) {
    let (proj, _) = sample();
    let pred = synthetic_prediction(proj.height, proj.width);
    let _g = common::gpu_lock();
    compare_on_sample(ctx, &proj, &pred, "synthetic prediction");
}

fn sample_frame_random_network(ctx: &GpuContext) {
    let (proj, sensor) = sample();
    let m = fidnet::model::Model::random(&fidnet::model::random::Topology::narrow(8), 3).unwrap();
    let t = Instant::now();
    let input = fidnet::stages::projection::build_input(&proj, &sensor, true);
    let pred = fidnet::cpu::forward(&m, &input, false).unwrap().labels;
    eprintln!(
        "random network on the CPU: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    let _g = common::gpu_lock();
    compare_on_sample(ctx, &proj, &pred, "random network");
}

/// Per-frame point counts: with `set_points(n)` only labels 0..n are written; the kernels' own time on
/// the sample frame (the adapter is lavapipe in CI, so these are CPU-emulation numbers).
fn set_points_and_timing(ctx: &GpuContext) {
    let (proj, _) = sample();
    let pred = synthetic_prediction(proj.height, proj.width);
    let _g = common::gpu_lock();
    let input = PostInput::from(&proj);
    let n = proj.px.len();
    let pixel = pixels_of(proj.width, &proj.px, &proj.py);
    let upload = |bytes: &[u8]| {
        ctx.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: None,
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE,
            })
    };
    let pb = upload(bytemuck::cast_slice(&pixel));
    let ub = upload(bytemuck::cast_slice(&proj.unproj_range));
    let rb = upload(bytemuck::cast_slice(&proj.range));
    let qb = upload(bytemuck::cast_slice(&pred));
    let sentinel = vec![0xdead_beefu32; n];
    let out = ctx.storage_buffer("labels", 4 * n as u64, wgpu::BufferUsages::empty());
    for post in [PostProcess::Nla, knn_default()] {
        let k = GpuPostProcess::new(ctx, &post, proj.height, proj.width, C).unwrap();
        let call = k
            .prepare(ctx, &bufs([&pb, &ub, &rb, &qb, &out]), n)
            .unwrap();
        assert_eq!(call.capacity(), n);
        ctx.queue
            .write_buffer(&out, 0, bytemuck::cast_slice(&sentinel));
        let half = n / 2;
        call.set_points(&ctx.queue, half).unwrap();
        submit(ctx, &call);
        let got: Vec<u32> = ctx.read_buffer(&out, 0, 4 * n as u64).unwrap();
        let cpu = assign(&post, &input, &pred, C);
        assert_eq!(&got[..half], &cpu[..half], "{post}: first half");
        assert!(
            got[half..].iter().all(|&v| v == 0xdead_beef),
            "{post}: wrote beyond n"
        );
        // Full frame, timed: submit + wait, after one warm-up.
        call.set_points(&ctx.queue, n).unwrap();
        let mut best = f64::INFINITY;
        for _ in 0..4 {
            let t = Instant::now();
            submit(ctx, &call);
            ctx.device
                .poll(wgpu::PollType::wait_indefinitely())
                .unwrap();
            best = best.min(t.elapsed().as_secs_f64() * 1e3);
        }
        let got: Vec<u32> = ctx.read_buffer(&out, 0, 4 * n as u64).unwrap();
        assert_eq!(got, cpu, "{post}: full frame");
        eprintln!(
            "{post} on {}: {best:.2} ms for {n} points (best of 4, submit + wait)",
            ctx.describe()
        );
    }
}

/// NLA and KNN are the same whether the CPU functions are called directly or through `assign`.
fn assign_dispatches() {
    let (proj, _) = sample();
    let pred = synthetic_prediction(proj.height, proj.width);
    let input = PostInput::from(&proj);
    assert_eq!(
        assign(&PostProcess::Nla, &input, &pred, C),
        nla(&input, &pred)
    );
    let p = KnnParams::default();
    assert_eq!(
        assign(&PostProcess::Knn(p), &input, &pred, C),
        knn(&input, &pred, &p, C)
    );
    assert_eq!(
        assign(&PostProcess::None, &input, &pred, C),
        fidnet::pipeline::point_labels_from_pixels(&proj, &pred)
    );
}

test_main!(
    cpu: [
        hand_made_cases_cpu,
        parsing_and_validation,
        assign_dispatches,
    ],
    gpu: [
        hand_made_cases_gpu,
        gpu_refuses_what_it_cannot_do,
        gpu_x80_image_is_bit_exact,
        sample_frame_synthetic_prediction,
        sample_frame_random_network,
        set_points_and_timing,
    ],
);
