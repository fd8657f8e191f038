"""A PyTorch twin of the authors' released FIDNet model (`network/ResNet.py`: `ResNet_34_point` +
`SemanticHead`, wrapped in `Final_Model`), with the authors' module names, so that `state_dict()`
has exactly the keys, shapes and order of `docs/reference.md` section 4.2 (260 entries for the released
configuration, 6,054,612 trainable parameters) and the forward pass is section 3:

* stem: four 1x1 conv (with bias) + BatchNorm + LeakyReLU, 8 -> 64 -> 128 -> 256 -> 512 (`x`);
* backbone: BasicBlocks [3, 4, 6, 3] of width 128, stride 2 in the first block of layer2-4, a 1x1
  conv + BN shortcut where the stride or width changes (`x_1` ... `x_4`);
* FID: x_2, x_3, x_4 bilinearly upsampled to x's size with align_corners=True, concatenated as
  [x, x_1, up(x_2), up(x_3), up(x_4)] (1024 channels);
* head: 1x1 conv + BN + LeakyReLU 1024 -> 512 -> 128, then a 1x1 conv to 20 logits (no softmax).

Every activation is LeakyReLU(0.01). `width_div` divides every width (at least 4 channels each, as
`Topology::narrow` in `src/model/random.rs`) for small test models; the released model is 1.

Used by `make_golden.py` and the tests; needs torch.
"""
import torch
import torch.nn.functional as F
from torch import nn

RELEASED_STEM = (64, 128, 256, 512)
RELEASED_WIDTH = 128
RELEASED_BLOCKS = (3, 4, 6, 3)
RELEASED_HEAD = (512, 128)


def narrow(c, width_div):
    """`c` divided by `width_div`, at least 4 (the Rust `Topology::narrow` rule)."""
    return max(c // width_div, 4)


def conv3x3(in_planes, out_planes, stride=1):
    return nn.Conv2d(in_planes, out_planes, kernel_size=3, stride=stride, padding=1, bias=False)


def conv1x1(in_planes, out_planes, stride=1):
    return nn.Conv2d(in_planes, out_planes, kernel_size=1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """torchvision's BasicBlock with LeakyReLU: conv1 (stride s) -> bn1 -> lrelu -> conv2 -> bn2,
    plus the identity or `downsample`, then lrelu."""

    expansion = 1

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = conv3x3(inplanes, planes, stride)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.LeakyReLU()
        self.conv2 = conv3x3(planes, planes)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample
        self.stride = stride

    def forward(self, x):
        identity = x
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        if self.downsample is not None:
            identity = self.downsample(x)
        return self.relu(out + identity)


class ResNet34Point(nn.Module):
    """The authors' `ResNet_34_point` backbone (the module registered as `backend`); returns the
    1024-channel (released widths) FID concatenation."""

    def __init__(self, in_channels=8, width_div=1, blocks=RELEASED_BLOCKS):
        super().__init__()
        stem = [narrow(c, width_div) for c in RELEASED_STEM]
        width = narrow(RELEASED_WIDTH, width_div)
        # Registration order = state_dict order: conv1, bn_0, conv2, bn, conv3, bn_1, conv4, bn_2.
        self.conv1 = nn.Conv2d(in_channels, stem[0], kernel_size=1)
        self.bn_0 = nn.BatchNorm2d(stem[0])
        self.relu_0 = nn.LeakyReLU()
        self.conv2 = nn.Conv2d(stem[0], stem[1], kernel_size=1)
        self.bn = nn.BatchNorm2d(stem[1])
        self.relu = nn.LeakyReLU()
        self.conv3 = nn.Conv2d(stem[1], stem[2], kernel_size=1)
        self.bn_1 = nn.BatchNorm2d(stem[2])
        self.relu_1 = nn.LeakyReLU()
        self.conv4 = nn.Conv2d(stem[2], stem[3], kernel_size=1)
        self.bn_2 = nn.BatchNorm2d(stem[3])
        self.relu_2 = nn.LeakyReLU()
        self.inplanes = stem[3]
        self.layer1 = self._make_layer(width, blocks[0])
        self.layer2 = self._make_layer(width, blocks[1], stride=2)
        self.layer3 = self._make_layer(width, blocks[2], stride=2)
        self.layer4 = self._make_layer(width, blocks[3], stride=2)
        self.out_channels = stem[3] + 4 * width

    def _make_layer(self, planes, blocks, stride=1):
        downsample = None
        if stride != 1 or self.inplanes != planes * BasicBlock.expansion:
            downsample = nn.Sequential(conv1x1(self.inplanes, planes, stride),
                                       nn.BatchNorm2d(planes))
        layers = [BasicBlock(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes
        layers += [BasicBlock(planes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x):
        x = self.relu_0(self.bn_0(self.conv1(x)))
        x = self.relu(self.bn(self.conv2(x)))
        x = self.relu_1(self.bn_1(self.conv3(x)))
        x = self.relu_2(self.bn_2(self.conv4(x)))
        x_1 = self.layer1(x)
        x_2 = self.layer2(x_1)
        x_3 = self.layer3(x_2)
        x_4 = self.layer4(x_3)
        size = x.shape[2:]
        res_2 = F.interpolate(x_2, size=size, mode="bilinear", align_corners=True)
        res_3 = F.interpolate(x_3, size=size, mode="bilinear", align_corners=True)
        res_4 = F.interpolate(x_4, size=size, mode="bilinear", align_corners=True)
        return torch.cat([x, x_1, res_2, res_3, res_4], dim=1)


class SemanticHead(nn.Module):
    """The authors' `SemanticHead`: 1x1 conv + BN + LeakyReLU twice, then 1x1 conv to the logits."""

    def __init__(self, num_class=20, input_channel=1024, width_div=1):
        super().__init__()
        h1, h2 = (narrow(c, width_div) for c in RELEASED_HEAD)
        self.conv_1 = nn.Conv2d(input_channel, h1, 1)
        self.bn1 = nn.BatchNorm2d(h1)
        self.relu_1 = nn.LeakyReLU()
        self.conv_2 = nn.Conv2d(h1, h2, 1)
        self.bn2 = nn.BatchNorm2d(h2)
        self.relu_2 = nn.LeakyReLU()
        self.semantic_output = nn.Conv2d(h2, num_class, 1)

    def forward(self, x):
        x = self.relu_1(self.bn1(self.conv_1(x)))
        x = self.relu_2(self.bn2(self.conv_2(x)))
        return self.semantic_output(x)


class FIDNet(nn.Module):
    """The authors' `Final_Model(backend, semantic_head)`: input [N, C, H, W] -> logits
    [N, classes, H, W] (no softmax; the prediction is the argmax)."""

    def __init__(self, in_channels=8, num_classes=20, width_div=1, blocks=RELEASED_BLOCKS):
        super().__init__()
        self.backend = ResNet34Point(in_channels, width_div, blocks)
        self.semantic_head = SemanticHead(num_classes, self.backend.out_channels, width_div)

    def forward(self, x):
        return self.semantic_head(self.backend(x))


def trainable_parameters(model):
    """What the authors' `utils.get_n_params` prints: the number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
