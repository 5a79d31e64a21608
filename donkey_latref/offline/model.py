"""The convolutional autoencoder of the paper's Table I, as a pure nn.Module.

Encoder: conv 16-32-64 (3x3, stride 2, padding 1, ReLU), flatten, FC -> latent
(ReLU). Decoder mirrored: FC -> 64x(H/8)x(W/8) (ReLU), transposed convs
64->32->16 (ReLU) and 16->3 (sigmoid). At the default 64x64 input the flatten
size is 64*8*8 = 4096, which is the paper's "FC 4096->256".

Where Table I is vague (see docs/method.md): the table lists "Deconv3 16 ...
Sigmoid" but the output must be an image, so the last layer maps 16->3
channels; the latent is 256 (Table I) although Section VI says 128 - it is
``latent_dim``.
"""
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass
class CAEConfig:
    """Architecture; saved with every model so it can be rebuilt and checked."""
    width: int = 64
    height: int = 64
    latent_dim: int = 256
    channels: tuple = (16, 32, 64)

    def __post_init__(self):
        self.channels = tuple(int(c) for c in self.channels)
        if self.width % 8 or self.height % 8:
            raise ValueError("CAE input size must be a multiple of 8, got %dx%d" % (self.width, self.height))

    @property
    def flat_dim(self):
        return self.channels[-1] * (self.height // 8) * (self.width // 8)

    def to_dict(self):
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d


class CAE(nn.Module):
    """x (N,3,H,W) in [0,1] -> (reconstruction in [0,1], latent h)."""

    def __init__(self, config: CAEConfig):
        super().__init__()
        self.config = config
        c1, c2, c3 = config.channels
        self.encoder_conv = nn.Sequential(
            nn.Conv2d(3, c1, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 3, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 3, stride=2, padding=1), nn.ReLU(inplace=True),
        )
        self.encoder_fc = nn.Sequential(nn.Linear(config.flat_dim, config.latent_dim), nn.ReLU(inplace=True))
        self.decoder_fc = nn.Sequential(nn.Linear(config.latent_dim, config.flat_dim), nn.ReLU(inplace=True))
        self.decoder_conv = nn.Sequential(
            nn.ConvTranspose2d(c3, c2, 3, stride=2, padding=1, output_padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(c2, c1, 3, stride=2, padding=1, output_padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(c1, 3, 3, stride=2, padding=1, output_padding=1), nn.Sigmoid(),
        )

    def encode(self, x):
        return self.encoder_fc(torch.flatten(self.encoder_conv(x), 1))

    def decode(self, h):
        c3 = self.config.channels[-1]
        z = self.decoder_fc(h).view(-1, c3, self.config.height // 8, self.config.width // 8)
        return self.decoder_conv(z)

    def forward(self, x):
        h = self.encode(x)
        return self.decode(h), h


def batch_pcc(x, x_rec, weights=None, eps=1e-8):
    """Per-sample Pearson correlation (paper eq. 8) in torch; same maths as onboard.pcc.

    ``weights`` (C x H x W, summing to 1), when given, weigh each pixel: the weighted correlation.
    The default weighs a pixel by how much it changes over the training frames
    (``training.pixel_weights``), so pixels that never change (a hood, a fisheye lens's black corners)
    weigh nothing (docs/method.md); None weighs every pixel the same (the paper's).
    num / sqrt(|a|^2 |b|^2 + eps^2): a constant frame (no variance) gets 0, and
    the exported graph has no branch (five ONNX nodes fewer than a where() on
    the denominator, ~20 us per frame on the car; docs/research/)."""
    a = torch.flatten(x, 1)
    b = torch.flatten(x_rec, 1)
    if weights is None:
        a = a - a.mean(dim=1, keepdim=True)
        b = b - b.mean(dim=1, keepdim=True)
    else:
        w = torch.flatten(weights).reshape(1, -1)
        root = torch.sqrt(w)               # sum(w a b) = sum((root a)(root b)): one product each
        a = (a - (a * w).sum(dim=1, keepdim=True)) * root
        b = (b - (b * w).sum(dim=1, keepdim=True)) * root
    num = (a * b).sum(dim=1)
    return num / torch.sqrt((a * a).sum(dim=1) * (b * b).sum(dim=1) + eps * eps)
