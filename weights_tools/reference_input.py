"""The authors' input pipeline (FIDNet `laserscan.py` + `Dataset_semanticKITTI.fill_spherical` /
`calculate_normal` / `prepare_input_label_semantic`), transcribed with NumPy and OpenCV as
`docs/reference.md` §1-2 describes it, to make an independent golden input tensor for the Rust tests.

    python3 weights_tools/reference_input.py SCAN.bin OUT.npy [--rows R0 R1]

Needs numpy and opencv-python(-headless). Writes the [8, H, W] float32 tensor (optionally only rows
R0..R1 of it, to keep fixtures small) and prints the projection counts.
"""
import argparse

import cv2
import numpy as np

H, W, FOV_UP, FOV_DOWN = 64, 2048, 3.0, -25.0


def project(points):
    fov_up = FOV_UP / 180.0 * np.pi
    fov_down = FOV_DOWN / 180.0 * np.pi
    fov = abs(fov_down) + abs(fov_up)
    xyz = points[:, 0:3]
    rem = points[:, 3]
    depth = np.linalg.norm(xyz, 2, axis=1)
    scan_x, scan_y, scan_z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    yaw = -np.arctan2(scan_y, scan_x)
    pitch = np.arcsin(scan_z / depth)
    proj_x = 0.5 * (yaw / np.pi + 1.0)
    proj_y = 1.0 - (pitch + abs(fov_down)) / fov
    proj_x *= W
    proj_y *= H
    proj_x = np.floor(proj_x)
    proj_x = np.minimum(W - 1, proj_x)
    proj_x = np.maximum(0, proj_x).astype(np.int32)
    proj_y = np.floor(proj_y)
    proj_y = np.minimum(H - 1, proj_y)
    proj_y = np.maximum(0, proj_y).astype(np.int32)
    # Closest point wins; stable order so equal depths resolve to the lowest index, as fidnet does.
    indices = np.arange(depth.shape[0])
    order = np.lexsort((indices, depth))[::-1]
    depth_o, idx_o = depth[order], indices[order]
    proj_range = np.full((H, W), -1, dtype=np.float32)
    proj_xyz = np.full((H, W, 3), -1, dtype=np.float32)
    proj_rem = np.full((H, W), -1, dtype=np.float32)
    proj_idx = np.full((H, W), -1, dtype=np.int32)
    py, px = proj_y[order], proj_x[order]
    proj_range[py, px] = depth_o
    proj_xyz[py, px] = xyz[order]
    proj_rem[py, px] = rem[order]
    proj_idx[py, px] = idx_o
    proj_mask = (proj_idx > 0).astype(np.int32)
    return proj_range, proj_xyz, proj_rem, proj_idx, proj_mask, fov, fov_down


def fill_spherical(range_image):
    height, width = range_image.shape
    mask = (1.0 - range_image) > 0.1
    dist, labels = cv2.distanceTransformWithLabels(
        mask.astype(np.uint8), cv2.DIST_L1, 5, labelType=cv2.DIST_LABEL_PIXEL)
    valid = range_image[range_image > 0.1]
    nearest = valid[labels.reshape(-1) - 1].reshape(height, width)
    blurred = cv2.GaussianBlur(nearest, (7, 7), 0)
    # The reference promotes to float64 here (f32 x int64 in its arithmetic), reference §2.2 step 5.
    merged = np.where(range_image > 0.1, range_image, blurred).astype(np.float64)
    return merged, labels, nearest, blurred


def calculate_normal(r, fov, fov_down):
    height, width = r.shape
    theta = np.pi * (2 * (np.arange(width) + 0.5) / width - 1)
    phi = (1 - (np.arange(height) + 0.5) / height) * fov - abs(fov_down)
    theta = np.tile(theta[None, :], (height, 1))
    phi = np.tile(phi[:, None], (1, width))
    kx = np.array([[-1, -1, -1], [0, 0, 0], [1, 1, 1]], dtype=np.float64)
    ky = np.array([[-1, 0, 1], [-1, 0, 1], [-1, 0, 1]], dtype=np.float64)
    px = cv2.filter2D(r, -1, kx, borderType=cv2.BORDER_REFLECT_101)
    py = cv2.filter2D(r, -1, ky, borderType=cv2.BORDER_REFLECT_101)
    r_phi = px / 6 / (fov / height)
    r_theta = py / 6 / (2 * np.pi / width)
    b = r_theta / (r * np.cos(phi))
    c = r_phi / r
    cp, sp, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    u0 = cp - sp * c
    u1 = b
    u2 = sp + cp * c
    n0 = ct * u0 - st * u1
    n1 = st * u0 + ct * u1
    n2 = u2
    m = np.maximum(np.maximum(np.abs(n0), np.abs(n1)), np.abs(n2))
    return np.stack([n1 / m, -n2 / m, n0 / m])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scan")
    ap.add_argument("out")
    ap.add_argument("--rows", type=int, nargs=2, default=None)
    args = ap.parse_args()
    points = np.fromfile(args.scan, dtype=np.float32).reshape(-1, 4)
    rng, xyz, rem, idx, mask, fov, fov_down = project(points)
    filled, labels, nearest, blurred = fill_spherical(rng)
    normals = calculate_normal(filled, fov, fov_down) * mask[None]
    scale = np.array([50, 50, 3], dtype=np.float32)
    x = np.concatenate([
        (xyz / scale).transpose(2, 0, 1),
        rem[None],
        (rng / 80)[None],
        normals.astype(np.float32),
    ]).astype(np.float32)
    if args.rows:
        x = x[:, args.rows[0]:args.rows[1]]
    np.save(args.out, np.ascontiguousarray(x))
    n = points.shape[0]
    print(f"points {n}, filled {int((idx >= 0).sum())}, shared {n - int((idx >= 0).sum())}")


if __name__ == "__main__":
    main()
