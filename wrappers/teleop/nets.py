"""The two networks of teleop-replay: the DCAE (image features) and the TDNN (the sensory-motor window).

Both follow the cloth-folding paper's shapes (Tables I and II), scaled by :class:`~.config.TeleopConfig`.
Their weights travel as plain arrays (:func:`weights`, :func:`load_weights`): a model file never holds code.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from stagegym.wrappers.teleop.config import TeleopConfig


def full_bn(inp: int, out: int, act: bool = True) -> nn.Sequential:
    """The paper's "fullBN": a fully connected layer with batch normalisation (and a ReLU unless ``act`` is off)."""
    layers: list[nn.Module] = [nn.Linear(inp, out), nn.BatchNorm1d(out)]
    if act:
        layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class DCAE(nn.Module):
    """Deep convolutional autoencoder (Table I): strided convs with batch norm down to a ``channels[-1]``-deep
    map, fullBN ``hidden``-``features``-``hidden``, then strided deconvs back to a 3-channel image in [0, 1].

    :meth:`encode` is the encoder half, whose middle layer gives the image features the TDNN reads.
    """

    def __init__(self, config: TeleopConfig) -> None:
        super().__init__()
        chans = (3, *config.channels)
        self.side = config.size // 2 ** len(config.channels)
        self.deep = chans[-1]
        flat = self.deep * self.side * self.side
        down: list[nn.Module] = []
        for a, b in zip(chans[:-1], chans[1:]):
            down += [nn.Conv2d(a, b, 4, stride=2, padding=1), nn.BatchNorm2d(b), nn.ReLU()]
        self.conv = nn.Sequential(*down)
        self.to_features = nn.Sequential(full_bn(flat, config.hidden), full_bn(config.hidden, config.features, act=False))
        self.from_features = nn.Sequential(full_bn(config.features, config.hidden), full_bn(config.hidden, flat))
        up: list[nn.Module] = []
        rev = chans[::-1]
        for i, (a, b) in enumerate(zip(rev[:-1], rev[1:])):
            up.append(nn.ConvTranspose2d(a, b, 4, stride=2, padding=1))
            if i < len(rev) - 2:
                up += [nn.BatchNorm2d(b), nn.ReLU()]
        self.deconv = nn.Sequential(*up)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        """Features ``(N, features)`` of float images ``(N, 3, size, size)`` in [0, 1]."""
        return self.to_features(self.conv(images).flatten(1))

    def decode(self, features: torch.Tensor) -> torch.Tensor:
        h = self.from_features(features).view(-1, self.deep, self.side, self.side)
        return torch.sigmoid(self.deconv(h))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.decode(self.encode(images))


class TDNN(nn.Module):
    """Time-delay network (Table II): fully connected layers with batch norm over a flattened window of rows
    ``[image features, motor signals]``, narrowing to a middle layer and widening back to the window.

    It is trained to reconstruct the window from a copy where the newest row's values are those of the row
    before (the motion copied forward); its newest output row is then the prediction of the next step.
    """

    def __init__(self, config: TeleopConfig) -> None:
        super().__init__()
        widths = config.tdnn_widths()
        self.window, self.row = config.window, config.row
        layers = [full_bn(a, b) for a, b in zip(widths[:-2], widths[1:-1])]
        layers.append(nn.Linear(widths[-2], widths[-1]))  # a linear output: the rows are standardised values
        self.net = nn.Sequential(*layers)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """Reconstructed windows ``(N, window, row)`` of windows ``(N, window, row)``."""
        return self.net(windows.flatten(1)).view(-1, self.window, self.row)


class TDNNEnsemble(nn.Module):
    """``config.ensemble`` TDNNs whose reconstructions are averaged (:func:`make_tdnn` builds one only for an
    ensemble of two or more, so a single network keeps a plain TDNN's weight names)."""

    def __init__(self, config: TeleopConfig, members: list[TDNN] | None = None) -> None:
        super().__init__()
        self.members = nn.ModuleList(members if members is not None else [TDNN(config) for _ in range(config.ensemble)])

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(windows) for m in self.members]).mean(dim=0)


def make_tdnn(config: TeleopConfig) -> nn.Module:
    """The TDNN of ``config``: one network, or an averaging ensemble of ``config.ensemble``."""
    return TDNN(config) if config.ensemble == 1 else TDNNEnsemble(config)


def weights(net: nn.Module, prefix: str) -> dict[str, np.ndarray]:
    """The network's state dict as named float32/int64 arrays (batch norm's counters included)."""
    return {f"{prefix}{k}": v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()}


def load_weights(net: nn.Module, arrays: dict[str, np.ndarray], prefix: str) -> None:
    """Load ``prefix``-named arrays strictly into ``net``; a missing, extra or misshapen tensor is a ValueError."""
    state = {k.removeprefix(prefix): torch.as_tensor(np.asarray(v)) for k, v in arrays.items() if k.startswith(prefix)}
    expected = net.state_dict()
    missing, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or extra:
        raise ValueError(f"{type(net).__name__} weights: missing {missing[:4]}, unexpected {extra[:4]}")
    for key, value in state.items():
        if expected[key].ndim == 0 and tuple(value.shape) == (1,):
            value = state[key] = value.reshape(())  # a counter: safetensors keeps scalars as one-element arrays
        if tuple(value.shape) != tuple(expected[key].shape) or value.dtype != expected[key].dtype:
            raise ValueError(f"{type(net).__name__} weight {key}: {value.dtype} {tuple(value.shape)}, expected {expected[key].dtype} {tuple(expected[key].shape)}")
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"{type(net).__name__} weight {key} is not finite")
    net.load_state_dict(state)


__all__ = ["DCAE", "TDNN", "full_bn", "load_weights", "weights"]
