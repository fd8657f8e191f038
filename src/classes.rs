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
