"""Make the golden fixtures in `tests/fixtures/`: a narrow FIDNet with seeded random weights and
non-trivial BatchNorm statistics, run by PyTorch on a crop of the bundled sample scan's input, and the
checkpoints that test `convert.py` without torch.

    python3 weights_tools/make_golden.py [--out tests/fixtures] [--width-div 8] [--seed 2021]

Needs torch (CPU is enough), numpy, safetensors and opencv (for `reference_input.py`). Writes:

* `golden_input.npy` [8, h, w] f32: rows/columns of the 64x2048 input that `reference_input.py`
  (the authors' NumPy+OpenCV pipeline) builds from `data/sample/000000.bin`. The default crop is
  15x250, odd and not a power of two, so stride-2 rounding (ceil) and the align_corners upsampling
  of 8x125 / 4x63 / 2x32 maps are exercised.
* `golden_w8.safetensors`: the model's state_dict in f32 without `num_batches_tracked` (written by the
  `safetensors` package, independently of `convert.py`).
* `golden_logits.npy` [20, h, w] f32: PyTorch's eval-mode logits computed in float32;
  `golden_logits_f64.npy`: the same computed in float64 (rounded to f32), a tighter reference.
* `golden_torch/25`: the same weights as `torch.save(model.state_dict(), '25')` with torch's default
  (zip) serialization, `num_batches_tracked` included: a narrow copy of the authors' released file.
* `tiny_wrapped.pth`: a tiny 5-channel model (width_div 32) saved as
  `{'state_dict': {'module.' + k: v}, 'epoch': 3, ...}` with plain Python values beside it;
  `tiny_legacy.pth`: the same bare state_dict in the legacy (non-zip) format;
  `tiny_reference.safetensors`: its f32 tensors.
* `golden_meta.json`: what was made, with the f32-vs-f64 difference of the PyTorch logits.

Weights: He-normal convolutions, small biases, BN gamma/beta random; BN running statistics are
first measured on the input itself (train-mode pass, cumulative average), then perturbed (mean
shifted by 0.3 sigma, variance scaled by 0.6-1.6), so folding BN is exercised with statistics that
are not the identity and activations stay O(1) through the 40 layers.
"""
import argparse
import collections
import copy
import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import torch
from safetensors.numpy import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import fidnet_torch  # noqa: E402

REPO = os.path.dirname(HERE)


def reference_input(scan, rows):
    """The [8, rows, 2048] input from `reference_input.py`, run as the script it is."""
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "input.npy")
        subprocess.run([sys.executable, os.path.join(HERE, "reference_input.py"), scan, out,
                        "--rows", str(rows[0]), str(rows[1])], check=True, stdout=subprocess.DEVNULL)
        return np.load(out)


def randomize(model, rng):
    """He-normal conv weights, small biases, random BN affine (statistics come later)."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.Conv2d):
                fan_in = m.in_channels * m.kernel_size[0] * m.kernel_size[1]
                w = rng.normal(0.0, np.sqrt(2.0 / fan_in), size=tuple(m.weight.shape))
                m.weight.copy_(torch.from_numpy(w))
                if m.bias is not None:
                    m.bias.copy_(torch.from_numpy(rng.uniform(-0.1, 0.1, size=m.out_channels)))
            elif isinstance(m, torch.nn.BatchNorm2d):
                m.weight.copy_(torch.from_numpy(rng.uniform(0.5, 1.5, size=m.num_features)))
                m.bias.copy_(torch.from_numpy(rng.normal(0.0, 0.2, size=m.num_features)))


def calibrate_and_perturb(model, x, rng):
    """Running statistics measured on `x` (one train-mode pass with a cumulative average), then
    perturbed so that they differ from the data's."""
    bns = [m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None
    model.train()
    with torch.no_grad():
        model(x)
    model.eval()
    with torch.no_grad():
        for m in bns:
            m.momentum = 0.1
            sigma = m.running_var.sqrt().numpy().astype(np.float64)
            shift = 0.3 * sigma * rng.normal(size=m.num_features)
            m.running_mean.add_(torch.from_numpy(shift).float())
            m.running_var.mul_(torch.from_numpy(rng.uniform(0.6, 1.6, size=m.num_features)).float())
            # The authors' file counts batches; a plausible count (25 epochs x 9,565 batches).
            m.num_batches_tracked.fill_(26 * 9565)


def random_bn_stats(model, rng):
    """Random running statistics (for the tiny model, whose outputs nobody checks)."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.from_numpy(rng.normal(0, 0.5, size=m.num_features)))
                m.running_var.copy_(torch.from_numpy(rng.uniform(0.5, 2.0, size=m.num_features)))
                m.num_batches_tracked.fill_(3)


def float_tensors(sd):
    """name -> contiguous f32 numpy array, without num_batches_tracked."""
    return collections.OrderedDict(
        (k, np.ascontiguousarray(v.detach().cpu().numpy().astype(np.float32)))
        for k, v in sd.items() if not k.endswith("num_batches_tracked"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(REPO, "tests", "fixtures"))
    ap.add_argument("--scan", default=os.path.join(REPO, "data", "sample", "000000.bin"))
    ap.add_argument("--width-div", type=int, default=8)
    ap.add_argument("--rows", type=int, nargs=2, default=(24, 39))
    ap.add_argument("--cols", type=int, nargs=2, default=(899, 1149))
    ap.add_argument("--seed", type=int, default=2021)
    args = ap.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    os.makedirs(args.out, exist_ok=True)
    out = lambda name: os.path.join(args.out, name)  # noqa: E731

    # Input crop from the authors' pipeline.
    full_rows = reference_input(args.scan, args.rows)
    inp = np.ascontiguousarray(full_rows[:, :, args.cols[0]:args.cols[1]]).astype(np.float32)
    c, h, w = inp.shape
    full_ref = os.path.join(REPO, "tests", "fixtures", "sample_input_reference.npy")
    if os.path.exists(full_ref):
        ref = np.load(full_ref)[:, args.rows[0]:args.rows[1], args.cols[0]:args.cols[1]]
        assert np.array_equal(ref, inp), "reference_input.py disagrees with sample_input_reference"
    np.save(out("golden_input.npy"), inp)

    # The narrow model: random weights, calibrated and perturbed BN statistics.
    model = fidnet_torch.FIDNet(in_channels=c, num_classes=20, width_div=args.width_div)
    randomize(model, rng)
    x = torch.from_numpy(inp)[None]
    calibrate_and_perturb(model, x, rng)
    with torch.no_grad():
        logits = model(x)[0].numpy()
        model64 = copy.deepcopy(model).double()
        logits64 = model64(x.double())[0].numpy()
    assert logits.shape == (20, h, w)
    np.save(out("golden_logits.npy"), np.ascontiguousarray(logits, dtype=np.float32))
    np.save(out("golden_logits_f64.npy"), np.ascontiguousarray(logits64.astype(np.float32)))
    sd = model.state_dict()
    tensors = float_tensors(sd)
    save_file(tensors, out(f"golden_w{args.width_div}.safetensors"))
    os.chmod(out(f"golden_w{args.width_div}.safetensors"), 0o644)
    os.makedirs(out("golden_torch"), exist_ok=True)
    torch.save(sd, out(os.path.join("golden_torch", "25")))

    # The tiny 5-channel model: a wrapped, module.-prefixed zip checkpoint and a legacy one.
    tiny = fidnet_torch.FIDNet(in_channels=5, num_classes=20, width_div=32)
    randomize(tiny, rng)
    random_bn_stats(tiny, rng)
    tsd = tiny.state_dict()
    wrapped = {
        "state_dict": collections.OrderedDict(("module." + k, v) for k, v in tsd.items()),
        "epoch": 3,
        "best_miou": 0.588,
        "args": {"backbone": "ResNet34_point", "batch_size": 2, "lr": [4e-4, 8e-4],
                 "betas": (0.9, 0.999), "resume": None, "tag": b"fidnet", "amp": True},
    }
    torch.save(wrapped, out("tiny_wrapped.pth"))
    torch.save(tsd, out("tiny_legacy.pth"), _use_new_zipfile_serialization=False)
    save_file(float_tensors(tsd), out("tiny_reference.safetensors"))
    os.chmod(out("tiny_reference.safetensors"), 0o644)

    top2 = np.sort(logits.reshape(20, -1), axis=0)[-2:]
    meta = {
        "made_by": "weights_tools/make_golden.py",
        "torch": torch.__version__, "numpy": np.__version__, "seed": args.seed,
        "scan": os.path.relpath(args.scan, REPO), "rows": list(args.rows), "cols": list(args.cols),
        "input_shape": [c, h, w], "width_div": args.width_div,
        "trainable_parameters": fidnet_torch.trainable_parameters(model),
        "state_dict_entries": len(sd),
        "max_abs_logit": float(np.abs(logits).max()),
        "max_abs_f32_minus_f64": float(np.abs(logits - logits64).max()),
        "min_top2_margin": float((top2[1] - top2[0]).min()),
        "labels_f32_vs_f64_agree": int((logits.argmax(0) == logits64.argmax(0)).sum()),
        "pixels": h * w,
        "classes_predicted": int(len(np.unique(logits.argmax(0)))),
        "tiny": {"in_channels": 5, "width_div": 32,
                 "trainable_parameters": fidnet_torch.trainable_parameters(tiny)},
    }
    with open(out("golden_meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")
    for k, v in meta.items():
        print(f"{k}: {v}")


if __name__ == "__main__":
    main()
