"""Train the demo weights: a narrow FIDNet of the released topology, trained on the bundled sample frame
with the authors' recipe (docs/reference.md section 8), so that `fidnet segment` shows real labels on the
bundled scan. It is a demonstration of the pipeline, overfitted to one frame, NOT the paper's model.

    python3 weights_tools/train_demo.py data/sample/000000.bin data/sample/000000.label \
        data/demo_w8.safetensors [--width-div 8] [--iters 1200] [--seed 0]

Recipe (from the authors' semantic_main.py / utils.py, section 8):
* input: the authors' 8-channel pipeline (reference_input.py), recomputed for each of the four sign
  flips of x and y (flip_sign augmentation), and a random horizontal roll in [100, W-100] every step;
* loss: 1.0 * weighted cross-entropy (w_c = 1/(frequency_c + 0.001), w_0 = 0) multiplied per pixel by
  mask * range / 100, then OHEM (mean of the top 15 % pixel losses), + 3.0 * Lovasz-softmax (classes
  present, class 0 ignored);
* AdamW, weight decay 0.005; a one-cycle learning rate peaking at 2e-3 (the authors' peak);
  BatchNorm in train mode; batch 1, random 64 x CROP column windows after the roll (CPU budget).
Writes f16 safetensors with the authors' key names, and prints time and training-frame accuracy.
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reference_input as ref  # noqa: E402
from fidnet_torch import FIDNet, trainable_parameters  # noqa: E402

LEARNING_MAP = {0: 0, 1: 0, 10: 1, 11: 2, 13: 5, 15: 3, 16: 5, 18: 4, 20: 5, 30: 6, 31: 7, 32: 8, 40: 9,
                44: 10, 48: 11, 49: 12, 50: 13, 51: 14, 52: 0, 60: 9, 70: 15, 71: 16, 72: 17, 80: 18, 81: 19,
                99: 0, 252: 1, 253: 7, 254: 6, 255: 8, 256: 5, 257: 5, 258: 4, 259: 5}


def build_views(points, labels):
    """Input tensor, label image and range-weighted mask for the four x/y sign flips."""
    views = []
    for fx in (1.0, -1.0):
        for fy in (1.0, -1.0):
            p = points.copy()
            p[:, 0] *= fx
            p[:, 1] *= fy
            rng, xyz, rem, idx, mask, fov, fov_down = ref.project(p)
            filled, _, _, _ = ref.fill_spherical(rng)
            normals = ref.calculate_normal(filled, fov, fov_down) * mask[None]
            scale = np.array([50, 50, 3], dtype=np.float32)
            x = np.concatenate([(xyz / scale).transpose(2, 0, 1), rem[None], (rng / 80)[None],
                                normals.astype(np.float32)]).astype(np.float32)
            lab = np.where(idx >= 0, labels[np.maximum(idx, 0)], 0).astype(np.int64)
            weight = (mask * np.maximum(rng, 0) / 100).astype(np.float32)
            views.append((x, lab, weight))
    return views


def lovasz_grad(gt_sorted):
    p = len(gt_sorted)
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.float().cumsum(0)
    union = gts + (1 - gt_sorted).float().cumsum(0)
    jaccard = 1.0 - intersection / union
    if p > 1:
        jaccard[1:p] = jaccard[1:p] - jaccard[0:-1]
    return jaccard


def lovasz_softmax(probas, labels, ignore=0):
    """Lovasz-softmax over pixels (per_image=False, classes='present'), as the authors use it."""
    c = probas.shape[1]
    probas = probas.permute(0, 2, 3, 1).reshape(-1, c)
    labels = labels.reshape(-1)
    valid = labels != ignore
    probas, labels = probas[valid], labels[valid]
    losses = []
    for k in range(c):
        fg = (labels == k).float()
        if fg.sum() == 0:
            continue
        errors = (fg - probas[:, k]).abs()
        errors_sorted, perm = torch.sort(errors, 0, descending=True)
        losses.append(torch.dot(errors_sorted, lovasz_grad(fg[perm])))
    return torch.stack(losses).mean()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scan")
    ap.add_argument("labels")
    ap.add_argument("out")
    ap.add_argument("--width-div", type=int, default=8)
    ap.add_argument("--iters", type=int, default=1200)
    ap.add_argument("--crop", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    torch.set_num_threads(args.threads)
    t0 = time.time()

    points = np.fromfile(args.scan, dtype=np.float32).reshape(-1, 4)
    raw = np.fromfile(args.labels, dtype=np.uint32) & 0xFFFF
    labels = np.array([LEARNING_MAP.get(int(v), 0) for v in raw], dtype=np.int64)
    views = build_views(points, labels)
    counts = np.bincount(labels, minlength=20).astype(np.float64)
    freq = counts / counts.sum()
    ce_w = torch.tensor(1.0 / (freq + 0.001), dtype=torch.float32)
    ce_w[0] = 0.0

    model = FIDNet(width_div=args.width_div)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.005)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=2e-3, total_steps=args.iters, pct_start=0.2)
    print(f"model: width_div {args.width_div}, {trainable_parameters(model)} parameters; "
          f"setup {time.time() - t0:.1f} s", flush=True)
    w = ref.W
    model.train()
    for it in range(args.iters):
        x, lab, weight = views[np.random.randint(4)]
        shift = np.random.randint(100, w - 100)
        c0 = np.random.randint(0, w - args.crop + 1)
        sl = slice(c0, c0 + args.crop)
        xb = torch.from_numpy(np.roll(x, shift, axis=2)[:, :, sl].copy())[None]
        lb = torch.from_numpy(np.roll(lab, shift, axis=1)[:, sl].copy())[None]
        wb = torch.from_numpy(np.roll(weight, shift, axis=1)[:, sl].copy())[None]
        logits = model(xb)
        ce = F.cross_entropy(logits, lb, weight=ce_w, reduction="none") * wb
        flat = ce.reshape(-1)
        k = max(1, int(0.15 * flat.numel()))
        wce = torch.topk(flat, k)[0].mean()
        loss = 1.0 * wce + 3.0 * lovasz_softmax(F.softmax(logits, dim=1), lb)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if it % 50 == 0 or it == args.iters - 1:
            print(f"iter {it:5d}  loss {loss.item():.4f}  lr {sched.get_last_lr()[0]:.2e}  "
                  f"{time.time() - t0:.0f} s", flush=True)

    # Training-frame accuracy on the unflipped view (2-D, eval mode), a quick check.
    model.eval()
    with torch.no_grad():
        x, lab, _ = views[0]
        pred = model(torch.from_numpy(x)[None])[0].argmax(0).numpy()
    valid = lab > 0
    print(f"2-D pixel accuracy on the training frame: {(pred[valid] == lab[valid]).mean():.4f}")
    elapsed = time.time() - t0

    from safetensors.numpy import save_file
    tensors = {k: v.detach().numpy().astype(np.float16) for k, v in model.state_dict().items()
               if not k.endswith("num_batches_tracked")}
    meta = {"trained_on": os.path.basename(args.scan), "iters": str(args.iters),
            "width_div": str(args.width_div), "seconds": f"{elapsed:.0f}", "seed": str(args.seed),
            "note": "fidnet demo weights: overfitted to one SemanticKITTI frame; not the paper's model"}
    tmp = args.out + ".tmp"
    save_file(tensors, tmp, metadata=meta)
    os.replace(tmp, args.out)
    print(json.dumps(meta))


if __name__ == "__main__":
    main()
