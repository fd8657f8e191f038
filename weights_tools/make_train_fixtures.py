"""The PyTorch twin of fidnet's training operations (`src/train/`): writes small seeded fixtures --
inputs, outputs and autograd gradients, in float64 -- that `tests/train_ops.rs` compares the Rust
reference backward with. Run by hand (CI has no torch; the fixtures are committed):

    python3 -m pip install torch safetensors      # CPU is enough
    python3 weights_tools/make_train_fixtures.py  # writes tests/data/train/*.safetensors

Every operation with a tensor output y is differentiated through `(y * dy).sum()` with a random
upstream gradient `dy` (stored); the losses are scalars and are differentiated directly.

`network.safetensors` is one train-mode step of a tiny FIDNet (`fidnet_torch.FIDNet`, widths / 32, one
block per layer, 5 input channels) for `tests/train_network.rs`; `adamw_curve.safetensors` 20 AdamW
steps of a narrow FIDNet on one fixed batch (the loss before each update) for `tests/train_twin.rs`.

    python3 weights_tools/make_train_fixtures.py --only adamw_curve   # one committed fixture
    python3 weights_tools/make_train_fixtures.py --released target/train-fixtures

`--trained DIR` writes `DIR/trained_step.safetensors` the same way from a trained state on real
data: the demo model (`data/demo_w4.safetensors`, which fidnet trained on the bundled frame) on two
64x512 windows of that frame, read from `DIR/trained_batch.safetensors` (`cargo run --release
--example write_train_batch -- DIR/trained_batch.safetensors`: the batch as fidnet builds it).

`--released DIR` writes `DIR/released_step.safetensors` (about 110 MB, so not committed): the
released architecture at 64x512, batch 2, no augmentation -- its state, the batch, one float64 step
(loss, logits and their gradient, every parameter's gradient, the running statistics after it), the
same step in float32, and the float32 loss curve of 20 AdamW steps on that batch at the first
epoch's learning rate -- which the ignored tests of `tests/train_twin.rs` compare fidnet with.

The losses are the authors' (IROS21-FIDNet-SemanticKITTI at 7f90b45): the weighted cross-entropy
and its hard-pixel mean as `semantic_main.py` writes them, the class weights of `utils.CE_Weight`,
and the Lovasz-Softmax functions of `utils.py` (Berman's `lovasz_losses.py`, MIT licence), copied
below with one change: `lovasz_grad` casts the foreground flags to the probabilities' dtype instead of
`.float()`, because `torch.dot` refuses a float32 vector against a float64 one (the authors' code runs
in float32 under autocast, where the two agree).
"""
import argparse
import os
import sys

import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn
from torch.autograd import Variable

try:
    from itertools import ifilterfalse
except ImportError:
    from itertools import filterfalse as ifilterfalse

OUT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "train"))
DT = torch.float64


# ---- the authors' definitions (utils.py), see the module docstring ---------------------------------

class CE_Weight:
    @staticmethod
    def get_weight():
        return [0.0,
                1.0 / (0.040818519255974316 + 0.001789309418528068 + 0.001),
                1.0 / (0.00016609538710764618 + 0.001),
                1.0 / (0.00039838616015114444 + 0.001),
                1.0 / (0.0020633612104619787 + 0.00010157861367183268 + 0.001),
                1.0 / (2.7879693665067774e-05 + 0.0016218197275284021 + 0.00011351574470342043
                       + 4.3840131989471124e-05 + 0.001),
                1.0 / (0.00017698551338515307 + 0.00016059776092534436 + 0.001),
                1.0 / (1.1065903904919655e-08 + 0.00012709999297008662 + 0.001),
                1.0 / (5.532951952459828e-09 + 3.745553104802113e-05 + 0.001),
                1.0 / (0.1987493871255525 + 4.7084144280367186e-05 + 0.001),
                1.0 / (0.014717169549888214 + 0.001),
                1.0 / (0.14392298360372 + 0.001),
                1.0 / (0.0039048553037472045 + 0.001),
                1.0 / (0.1326861944777486 + 0.001),
                1.0 / (0.0723592229456223 + 0.001),
                1.0 / (0.26681502148037506 + 0.001),
                1.0 / (0.006035012012626033 + 0.001),
                1.0 / (0.07814222006271769 + 0.001),
                1.0 / (0.002855498193863172 + 0.001),
                1.0 / (0.0006155958086189918 + 0.001)]


def isnan(x):
    return x != x


def mean(l, ignore_nan=False, empty=0):
    l = iter(l)
    if ignore_nan:
        l = ifilterfalse(isnan, l)
    try:
        n = 1
        acc = next(l)
    except StopIteration:
        if empty == 'raise':
            raise ValueError('Empty mean')
        return empty
    for n, v in enumerate(l, 2):
        acc += v
    if n == 1:
        return acc
    return acc / n


def lovasz_grad(gt_sorted, dtype):
    p = len(gt_sorted)
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.to(dtype).cumsum(0)
    union = gts + (1 - gt_sorted).to(dtype).cumsum(0)
    jaccard = 1. - intersection / union
    if p > 1:  # cover 1-pixel case
        jaccard[1:p] = jaccard[1:p] - jaccard[0:-1]
    return jaccard


def lovasz_softmax(probas, labels, classes='present', per_image=False, ignore=None):
    if per_image:
        loss = mean(lovasz_softmax_flat(*flatten_probas(prob.unsqueeze(0), lab.unsqueeze(0), ignore),
                                        classes=classes)
                    for prob, lab in zip(probas, labels))
    else:
        loss = lovasz_softmax_flat(*flatten_probas(probas, labels, ignore), classes=classes)
    return loss


def lovasz_softmax_flat(probas, labels, classes='present'):
    if probas.numel() == 0:
        return probas * 0.
    C = probas.size(1)
    losses = []
    class_to_sum = list(range(C)) if classes in ['all', 'present'] else classes
    for c in class_to_sum:
        fg = (labels == c).to(probas.dtype)
        if (classes == 'present' and fg.sum() == 0):
            continue
        if C == 1:
            if len(classes) > 1:
                raise ValueError('Sigmoid output possible only with 1 class')
            class_pred = probas[:, 0]
        else:
            class_pred = probas[:, c]
        errors = (Variable(fg) - class_pred).abs()
        errors_sorted, perm = torch.sort(errors, 0, descending=True)
        perm = perm.data
        fg_sorted = fg[perm]
        losses.append(torch.dot(errors_sorted, Variable(lovasz_grad(fg_sorted, probas.dtype))))
    return mean(losses)


def flatten_probas(probas, labels, ignore=None):
    if probas.dim() == 3:
        B, H, W = probas.size()
        probas = probas.view(B, 1, H, W)
    B, C, H, W = probas.size()
    probas = probas.permute(0, 2, 3, 1).contiguous().view(-1, C)
    labels = labels.view(-1)
    if ignore is None:
        return probas, labels
    valid = (labels != ignore)
    vprobas = probas[torch.squeeze(torch.nonzero(valid))]
    vlabels = labels[valid]
    return vprobas, vlabels


class Lovasz_softmax(nn.Module):
    def __init__(self, classes='present', per_image=False, ignore=None):
        super(Lovasz_softmax, self).__init__()
        self.classes = classes
        self.per_image = per_image
        self.ignore = ignore

    def forward(self, probas, labels):
        return lovasz_softmax(probas, labels, self.classes, self.per_image, self.ignore)


def authors_cross_entropy(semantic_output, semantic_label, semantic_label_mask, top_k_percent_pixels=0.15):
    """semantic_main.py's loss_ce, line for line (the weight list as float64 here)."""
    weight = torch.tensor(CE_Weight.get_weight(), dtype=semantic_output.dtype)
    WCE = nn.CrossEntropyLoss(weight=weight, ignore_index=255, reduction='none')
    pixel_losses = WCE(semantic_output, semantic_label) * semantic_label_mask
    pixel_losses = pixel_losses.contiguous().view(-1)
    if top_k_percent_pixels == 1.0:
        loss_ce = pixel_losses.mean()
    else:
        top_k_pixels = int(top_k_percent_pixels * pixel_losses.numel())
        pixel_losses, _ = torch.topk(pixel_losses, top_k_pixels)
        loss_ce = pixel_losses.mean()
    return loss_ce


def authors_total_loss(semantic_output, semantic_label, semantic_label_mask):
    """semantic_main.py: weight_WCE 1.0 * loss_ce + weight_LS 3.0 * LS_loss.mean()."""
    LS = Lovasz_softmax(ignore=0)
    loss_ce = authors_cross_entropy(semantic_output, semantic_label, semantic_label_mask)
    LS_loss = LS(F.softmax(semantic_output, dim=1), semantic_label)
    return 1.0 * loss_ce + 3.0 * LS_loss.mean(), loss_ce, LS_loss


# ---- fixtures ---------------------------------------------------------------------------------------

def leaf(*shape, scale=1.0, shift=0.0):
    return (torch.randn(*shape, dtype=DT) * scale + shift).requires_grad_()


def grads_of(y, inputs):
    """y and the gradients of (y * dy).sum() with respect to inputs, with the random dy."""
    dy = torch.randn(y.shape, dtype=DT)
    g = torch.autograd.grad((y * dy).sum(), inputs)
    return dy, [t.detach() for t in g]


def labels_and_mask(batch, classes, h, w):
    """Labels with some 0 (unlabelled) and a mask = projected mask * range / 100 (0 at empty pixels)."""
    labels = torch.randint(0, classes, (batch, h, w))
    labels[torch.rand(batch, h, w) < 0.2] = 0
    proj_range = torch.rand(batch, h, w, dtype=DT) * 80.0 + 1.0
    proj_mask = (torch.rand(batch, h, w) > 0.15).to(DT)
    return labels, proj_mask * proj_range / 100.0


def conv_fixtures():
    t = {}
    for kernel, stride, bias in [(1, 1, True), (1, 2, False), (3, 1, False), (3, 2, False), (3, 1, True)]:
        name = f"k{kernel}s{stride}{'b' if bias else ''}"
        x = leaf(2, 3, 5, 7)
        w = leaf(4, 3, kernel, kernel)
        b = leaf(4) if bias else None
        y = F.conv2d(x, w, b, stride=stride, padding=(kernel - 1) // 2)
        inputs = [x, w] + ([b] if bias else [])
        dy, g = grads_of(y, inputs)
        t.update({f"{name}.x": x, f"{name}.weight": w, f"{name}.dy": dy, f"{name}.y": y,
                  f"{name}.dx": g[0], f"{name}.dweight": g[1]})
        if bias:
            t.update({f"{name}.bias": b, f"{name}.dbias": g[2]})
    return t


def batchnorm_fixtures():
    bn = nn.BatchNorm2d(3, eps=1e-5, momentum=0.1).to(DT)
    with torch.no_grad():
        bn.weight.copy_(torch.rand(3, dtype=DT) + 0.5)
        bn.bias.copy_(torch.randn(3, dtype=DT) * 0.2)
        bn.running_mean.copy_(torch.randn(3, dtype=DT) * 0.3)
        bn.running_var.copy_(torch.rand(3, dtype=DT) + 0.5)
    start = {"running_mean": bn.running_mean.clone(), "running_var": bn.running_var.clone()}
    bn.train()
    x = leaf(2, 3, 4, 5, scale=2.0, shift=0.7)
    y = bn(x)
    dy, (dx, dgamma, dbeta) = grads_of(y, [x, bn.weight, bn.bias])
    return {"x": x, "gamma": bn.weight, "beta": bn.bias, "running_mean": start["running_mean"],
            "running_var": start["running_var"], "dy": dy, "y": y,
            "running_mean_after": bn.running_mean, "running_var_after": bn.running_var,
            "dx": dx, "dgamma": dgamma, "dbeta": dbeta}


def pointwise_fixtures():
    x = leaf(2, 3, 4, 5)
    y = F.leaky_relu(x, negative_slope=0.01)
    dy, (dx,) = grads_of(y, [x])
    a, b = leaf(2, 3, 4, 5), leaf(2, 3, 4, 5)
    s = a + b
    ds, (da, db) = grads_of(s, [a, b])
    return {"leaky.x": x, "leaky.dy": dy, "leaky.y": y, "leaky.dx": dx,
            "add.a": a, "add.b": b, "add.dy": ds, "add.y": s, "add.da": da, "add.db": db}


def fid_fixtures():
    t = {}
    for h, w, oh, ow in [(3, 4, 5, 7), (2, 3, 8, 13), (1, 4, 3, 9), (4, 8, 16, 32)]:
        name = f"up{h}x{w}to{oh}x{ow}"
        x = leaf(2, 2, h, w)
        y = F.interpolate(x, size=(oh, ow), mode="bilinear", align_corners=True)
        dy, (dx,) = grads_of(y, [x])
        t.update({f"{name}.x": x, f"{name}.dy": dy, f"{name}.y": y, f"{name}.dx": dx})
    parts = [leaf(2, c, 3, 4) for c in (2, 3, 1)]
    y = torch.cat(parts, dim=1)
    dy, g = grads_of(y, parts)
    t.update({"concat.dy": dy, "concat.y": y})
    for i, (p, d) in enumerate(zip(parts, g)):
        t.update({f"concat.x{i}": p, f"concat.dx{i}": d})
    return t


def softmax_fixtures():
    z = leaf(2, 5, 3, 4, scale=2.0)
    p = F.softmax(z, dim=1)
    dy, (dz,) = grads_of(p, [z])
    return {"z": z, "dy": dy, "p": p, "dz": dz}


def loss_fixtures():
    t = {}
    labels, mask = labels_and_mask(2, 20, 6, 8)
    logits = leaf(2, 20, 6, 8, scale=3.0)
    ce = authors_cross_entropy(logits, labels, mask)
    (dlogits,) = torch.autograd.grad(ce, [logits])
    t.update({"ce.logits": logits, "ce.labels": labels, "ce.mask": mask, "ce.loss": ce.reshape(1),
              "ce.dlogits": dlogits})
    # Lovasz on probabilities, 6 classes, class 4 absent from the labels.
    lab = torch.randint(0, 6, (2, 5, 7))
    lab[lab == 4] = 3
    lab[torch.rand(2, 5, 7) < 0.2] = 0
    probs = F.softmax(torch.randn(2, 6, 5, 7, dtype=DT) * 2.0, dim=1).requires_grad_()
    lv = Lovasz_softmax(ignore=0)(probs, lab)
    (dprobs,) = torch.autograd.grad(lv, [probs])
    t.update({"lovasz.probs": probs, "lovasz.labels": lab, "lovasz.loss": lv.reshape(1),
              "lovasz.dprobs": dprobs})
    # Ties: probabilities on a coarse grid, so that many errors are equal; the loss only.
    levels = torch.tensor([0.125, 0.25, 0.5, 0.75], dtype=DT)
    tied = levels[torch.randint(0, 4, (2, 6, 5, 7))]
    t.update({"ties.probs": tied, "ties.labels": lab,
              "ties.loss": Lovasz_softmax(ignore=0)(tied, lab).reshape(1)})
    # The whole loss of the authors' training step.
    labels, mask = labels_and_mask(2, 20, 6, 8)
    logits = leaf(2, 20, 6, 8, scale=3.0)
    total, ce, ls = authors_total_loss(logits, labels, mask)
    (dlogits,) = torch.autograd.grad(total, [logits])
    t.update({"total.logits": logits, "total.labels": labels, "total.mask": mask,
              "total.loss": total.reshape(1), "total.ce": ce.reshape(1), "total.lovasz": ls.reshape(1),
              "total.dlogits": dlogits})
    return t


def optimizer_fixtures():
    t = {}
    steps = 3
    start = torch.randn(37, dtype=DT)
    grads = [torch.randn(37, dtype=DT) for _ in range(steps)]
    t["param"] = start
    for i, g in enumerate(grads):
        t[f"grad{i}"] = g
    cases = {
        "adamw": lambda p: torch.optim.AdamW([p], lr=2e-3, betas=(0.9, 0.999), eps=1e-8,
                                             weight_decay=0.005, foreach=False),
        "sgd": lambda p: torch.optim.SGD([p], lr=0.1, foreach=False),
        "sgd_momentum": lambda p: torch.optim.SGD([p], lr=0.1, momentum=0.9, weight_decay=1e-4,
                                                  foreach=False),
    }
    for name, make in cases.items():
        p = start.clone().requires_grad_()
        opt = make(p)
        for i, g in enumerate(grads):
            opt.zero_grad()
            p.grad = g.clone()
            opt.step()
            t[f"{name}.after{i}"] = p.detach().clone()
    return t


def twin_model(dtype, width_div, blocks, in_channels=8):
    """The PyTorch twin with seeded random BatchNorm affine parameters and running statistics (so
    that folding and the running update are exercised), the rest PyTorch's default init."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from fidnet_torch import FIDNet
    model = FIDNet(in_channels=in_channels, width_div=width_div, blocks=blocks).to(dtype)
    with torch.no_grad():
        for name, b in model.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, dtype=dtype) * 0.3)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, dtype=dtype) + 0.5)
        for name, p in model.named_parameters():
            if p.dim() == 1 and (".bn" in name or "downsample.1" in name):
                p.copy_(torch.rand(p.shape, dtype=dtype) + 0.5 if name.endswith("weight")
                        else torch.randn(p.shape, dtype=dtype) * 0.2)
    return model


def state_of(model):
    return {k: v.detach().clone() for k, v in model.state_dict().items()
            if not k.endswith("num_batches_tracked")}


def one_step(model, x, labels, mask):
    """One train-mode forward (the running statistics move), the authors' loss and every
    parameter's gradient, with the logits and their gradient."""
    model.train()
    logits = model(x)
    total, ce, ls = authors_total_loss(logits, labels, mask)
    params = [p for _, p in model.named_parameters()]
    grads = torch.autograd.grad(total, [logits] + params)
    out = {"logits": logits, "dlogits": grads[0], "loss": total.reshape(1), "ce": ce.reshape(1),
           "lovasz": ls.reshape(1)}
    out.update({f"grad.{n}": g for (n, _), g in zip(model.named_parameters(), grads[1:])})
    out.update({f"after.{k}": v for k, v in model.state_dict().items()
                if k.endswith("running_mean") or k.endswith("running_var")})
    return out


#: The first epoch's learning rate of the authors' table (docs/reference.md section 8).
FIRST_EPOCH_LR = 4e-4


def adamw_losses(model, x, labels, mask, steps):
    """The loss before each of `steps` AdamW steps (the authors' settings) on one fixed batch."""
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=FIRST_EPOCH_LR, betas=(0.9, 0.999), eps=1e-8,
                            weight_decay=0.005, foreach=False)
    losses = []
    for _ in range(steps):
        opt.zero_grad()
        total, _, _ = authors_total_loss(model(x), labels, mask)
        total.backward()
        opt.step()
        losses.append(total.detach().to(torch.float64).item())
        print(f"  step {len(losses)}: loss {losses[-1]:.6f}", flush=True)
    return torch.tensor(losses, dtype=torch.float64)


def adamw_curve_fixtures():
    """20 AdamW steps of a narrow FIDNet (widths / 16, one block per layer, 8 input channels) on
    one 16x64 batch of 2, in float64: the starting state (f32 values), the batch and the losses."""
    torch.manual_seed(3131)
    model = twin_model(DT, 16, (1, 1, 1, 1))
    with torch.no_grad():
        for v in model.state_dict().values():
            if v.is_floating_point():
                v.copy_(v.to(torch.float32).to(DT))
    state = state_of(model)
    x = torch.randn(2, 8, 16, 64, dtype=torch.float32)
    labels, mask = labels_and_mask(2, 20, 16, 64)
    mask = mask.to(torch.float32)
    losses = adamw_losses(model, x.to(DT), labels, mask.to(DT), 20)
    t = {f"param.{k}": v.to(torch.float32) for k, v in state.items()}
    t.update({"input": x, "labels": labels, "mask": mask, "losses": losses,
              "lr": torch.tensor([FIRST_EPOCH_LR], dtype=DT)})
    return t


def released_step_fixtures():
    """The released architecture at 64x512, batch 2: a float64 step, a float32 step and a float32
    20-step AdamW curve from one state (its values f32, as fidnet trains) and one batch."""
    torch.manual_seed(3132)
    model = twin_model(torch.float32, 1, (3, 4, 6, 3))
    state32 = state_of(model)
    x = torch.randn(2, 8, 64, 512, dtype=torch.float32)
    labels, mask = labels_and_mask(2, 20, 64, 512)
    mask = mask.to(torch.float32)
    t = {f"param.{k}": v for k, v in state32.items()}
    t.update({"input": x, "labels": labels, "mask": mask,
              "lr": torch.tensor([FIRST_EPOCH_LR], dtype=DT)})
    print("released step, float64 ...", flush=True)
    model64 = twin_model(DT, 1, (3, 4, 6, 3))
    model64.load_state_dict({k: v.to(DT) for k, v in state32.items()}, strict=False)
    t.update(one_step(model64, x.to(DT), labels, mask.to(DT)))
    del model64
    print("released step, float32 ...", flush=True)
    step32 = one_step(model, x, labels, mask)
    t.update({f"f32.{k}": v for k, v in step32.items() if k.startswith("grad.") or k == "loss"})
    model.load_state_dict(state32, strict=False)
    print("released AdamW curve, float32 ...", flush=True)
    t["curve.losses"] = adamw_losses(model, x, labels, mask, 20)
    return t


def trained_step_fixtures(batch_path):
    """The demo model (data/demo_w4.safetensors, trained by fidnet on the bundled frame) on a batch
    of that real frame (written by `cargo run --release --example write_train_batch`): a float64
    and a float32 step from the trained state, keyed as `released_step_fixtures` keys its step."""
    from safetensors.torch import load_file
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from fidnet_torch import FIDNet
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    state32 = {k: v.to(torch.float32)
               for k, v in load_file(os.path.join(repo, "data", "demo_w4.safetensors")).items()}
    batch = load_file(batch_path)
    x, labels, mask = batch["input"], batch["labels"], batch["mask"]
    t = {f"param.{k}": v for k, v in state32.items() if not k.endswith("num_batches_tracked")}
    t.update({"input": x, "labels": labels, "mask": mask})
    steps = {}
    for dtype in (DT, torch.float32):
        model = FIDNet(in_channels=8, width_div=4, blocks=(3, 4, 6, 3)).to(dtype)
        model.load_state_dict({k: v.to(dtype) for k, v in state32.items()}, strict=False)
        print(f"trained (demo) step, {dtype} ...", flush=True)
        steps[dtype] = one_step(model, x.to(dtype), labels, mask.to(dtype))
    t.update(steps[DT])
    t.update({f"f32.{k}": v for k, v in steps[torch.float32].items()
              if k.startswith("grad.") or k == "loss"})
    return t


def network_fixtures():
    """One train-mode step of a tiny FIDNet (the twin of weights_tools/fidnet_torch.py: released
    topology, widths divided by 32, one block per layer, 5 input channels): the authors' loss, every
    parameter's gradient and the BatchNorm running statistics after the forward."""
    import sys
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from fidnet_torch import FIDNet
    model = FIDNet(in_channels=5, width_div=32, blocks=(1, 1, 1, 1)).to(DT)
    with torch.no_grad():
        for name, b in model.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, dtype=DT) * 0.3)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, dtype=DT) + 0.5)
        for name, p in model.named_parameters():
            if p.dim() == 1 and (".bn" in name or "downsample.1" in name):
                p.copy_(torch.rand(p.shape, dtype=DT) + 0.5 if name.endswith("weight")
                        else torch.randn(p.shape, dtype=DT) * 0.2)
    state = {k: v.detach().clone() for k, v in model.state_dict().items()
             if not k.endswith("num_batches_tracked")}
    x = torch.randn(2, 5, 6, 10, dtype=DT)
    labels, mask = labels_and_mask(2, 20, 6, 10)
    model.train()
    logits = model(x)
    total, ce, ls = authors_total_loss(logits, labels, mask)
    names = [n for n, _ in model.named_parameters()]
    grads = torch.autograd.grad(total, [p for _, p in model.named_parameters()])
    t = {f"param.{k}": v for k, v in state.items()}
    t.update({"input": x, "labels": labels, "mask": mask, "logits": logits,
              "loss": total.reshape(1), "ce": ce.reshape(1), "lovasz": ls.reshape(1)})
    t.update({f"grad.{n}": g for n, g in zip(names, grads)})
    t.update({f"after.{k}": v for k, v in model.state_dict().items()
              if k.endswith("running_mean") or k.endswith("running_var")})
    return t


def save(name, tensors, out=OUT):
    tensors = {k: v.detach().clone().contiguous() for k, v in tensors.items()}
    path = os.path.join(out, f"{name}.safetensors")
    save_file(tensors, path, metadata={"made_by": "weights_tools/make_train_fixtures.py",
                                       "torch": torch.__version__})
    print(f"{path}: {len(tensors)} tensors, {os.path.getsize(path)} bytes")


COMMITTED = [("conv", conv_fixtures), ("batchnorm", batchnorm_fixtures),
             ("pointwise", pointwise_fixtures), ("fid", fid_fixtures),
             ("softmax", softmax_fixtures), ("loss", loss_fixtures),
             ("optim", optimizer_fixtures), ("network", network_fixtures),
             ("adamw_curve", adamw_curve_fixtures)]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", help="write only this committed fixture (e.g. adamw_curve)")
    ap.add_argument("--released", metavar="DIR",
                    help="write DIR/released_step.safetensors (not committed) and nothing else")
    ap.add_argument("--trained", metavar="DIR",
                    help="write DIR/trained_step.safetensors from DIR/trained_batch.safetensors "
                         "(cargo run --release --example write_train_batch) and nothing else")
    args = ap.parse_args()
    if args.trained:
        batch = os.path.join(args.trained, "trained_batch.safetensors")
        save("trained_step", trained_step_fixtures(batch), args.trained)
        return
    if args.released:
        os.makedirs(args.released, exist_ok=True)
        save("released_step", released_step_fixtures(), args.released)
        return
    torch.manual_seed(31)
    os.makedirs(OUT, exist_ok=True)
    for name, make in COMMITTED:
        if args.only in (None, name):
            save(name, make())


if __name__ == "__main__":
    main()
