//! SemanticKITTI classes (`semantic-kitti.yaml`): names, the learning map (original id → 0–19) and its
//! inverse, and the colour map (stored BGR in the yaml; given here as BGR too).

/// Learning classes 0–19 (0 = unlabeled).
pub const NUM_CLASSES: usize = 20;

/// Name of each learning class.
pub const NAMES: [&str; NUM_CLASSES] = [
    "unlabeled",
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// `learning_map_inv`: learning class → original SemanticKITTI id.
pub const LEARNING_MAP_INV: [u16; NUM_CLASSES] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

/// Colour of each learning class, BGR as in the yaml's `color_map`.
pub const COLORS_BGR: [[u8; 3]; NUM_CLASSES] = [
    [0, 0, 0],
    [245, 150, 100],
    [245, 230, 100],
    [150, 60, 30],
    [180, 30, 80],
    [255, 0, 0],
    [30, 30, 255],
    [200, 40, 255],
    [90, 30, 150],
    [255, 0, 255],
    [255, 150, 255],
    [75, 0, 75],
    [75, 0, 175],
    [0, 200, 255],
    [50, 120, 255],
    [0, 175, 0],
    [0, 60, 135],
    [80, 240, 150],
    [150, 240, 255],
    [0, 0, 255],
];

/// `content` of `semantic-kitti.yaml`: each original id's share of all points of the training set,
/// in ascending id order (the source of the cross-entropy class weights, `train::loss`).
pub const CONTENT: [(u16, f64); 34] = [
    (0, 0.018889854628292943),
    (1, 0.0002937197336781505),
    (10, 0.040818519255974316),
    (11, 0.00016609538710764618),
    (13, 2.7879693665067774e-05),
    (15, 0.00039838616015114444),
    (16, 0.0),
    (18, 0.0020633612104619787),
    (20, 0.0016218197275284021),
    (30, 0.00017698551338515307),
    (31, 1.1065903904919655e-08),
    (32, 5.532951952459828e-09),
    (40, 0.1987493871255525),
    (44, 0.014717169549888214),
    (48, 0.14392298360372),
    (49, 0.0039048553037472045),
    (50, 0.1326861944777486),
    (51, 0.0723592229456223),
    (52, 0.002395131480328884),
    (60, 4.7084144280367186e-05),
    (70, 0.26681502148037506),
    (71, 0.006035012012626033),
    (72, 0.07814222006271769),
    (80, 0.002855498193863172),
    (81, 0.0006155958086189918),
    (99, 0.009923127583046915),
    (252, 0.001789309418528068),
    (253, 0.00012709999297008662),
    (254, 0.00016059776092534436),
    (255, 3.745553104802113e-05),
    (256, 0.0),
    (257, 0.00011351574470342043),
    (258, 0.00010157861367183268),
    (259, 4.3840131989471124e-05),
];

/// `learning_map`: original id (low 16 bits of a label) → learning class; unknown ids map to 0.
pub fn learning_map(original: u16) -> u32 {
    match original {
        10 | 252 => 1,
        11 => 2,
        15 => 3,
        18 | 258 => 4,
        13 | 16 | 20 | 256 | 257 | 259 => 5,
        30 | 254 => 6,
        31 | 253 => 7,
        32 | 255 => 8,
        40 | 60 => 9,
        44 => 10,
        48 => 11,
        49 => 12,
        50 => 13,
        51 => 14,
        70 => 15,
        71 => 16,
        72 => 17,
        80 => 18,
        81 => 19,
        _ => 0,
    }
}

/// RGB colour of a learning class (the BGR table swapped); out-of-range classes are grey.
pub fn color_rgb(class: u32) -> [u8; 3] {
    match COLORS_BGR.get(class as usize) {
        Some(&[b, g, r]) => [r, g, b],
        None => [128, 128, 128],
    }
}
