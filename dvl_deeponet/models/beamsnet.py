"""BeamsNet baselines (Cohen & Klein, Eng. Appl. Artif. Intell. 114 (2022) 105216): V1 (IMU + DVL), V2 (DVL only).

The layers follow the authors' released code (github.com/ansfl/BeamsNet, folder code/, commit 56c1962; their
PROVENANCE.md ships beside the weights), so their released state_dicts load with `pretrained=<file>`, or with
`pretrained="released"`: the files of that commit, fetched and verified by models/beamsnet_weights.py.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ..config.files import load_error, load_tensors
from ..errors import ConfigError
from .base import Estimator
from .deeponet import mlp


def released_state_dict(path: str | Path, key_map: dict[str, str], expected: dict[str, torch.Tensor],
                        network: str) -> dict[str, torch.Tensor]:
    """The released state_dict at `path`, renamed by `key_map` and checked against `expected`.

    Every tensor of the file must be used and every parameter of the module set, with the same shapes
    (strict loading).

    Args:
        path: the released file (model.pretrained), read weights-only.
        key_map: released key prefix -> this module's key prefix.
        expected: the module's own state_dict, whose keys and shapes the file must match.
        network: the network's name, for the message (e.g. BeamsNetV1).

    Returns:
        The file's tensors under this module's keys.

    Raises:
        ConfigError: naming the file and what was expected: unreadable, not a state_dict, or tensors missing,
            unexpected or of other shapes (named by their released keys).
    """
    path = Path(path)
    expected_layout = ", ".join(f"{key} {tuple(value.shape)}"
                                for key, value in original_layout(key_map, expected).items())
    try:
        state = load_tensors(path)
    except Exception as err:  # any unreadable file (missing, not a pickle, unsafe content) is one user error
        raise ConfigError(f"model.pretrained={path}: cannot read it as a PyTorch state_dict of {network} "
                          f"({load_error(err)})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ConfigError(f"model.pretrained={path}: expected a state_dict (name -> tensor) of {network}, "
                          f"got {type(state).__name__}")
    renamed = {rename(key, key_map): value for key, value in state.items()}
    problems = []
    if missing := [key for key in expected if key not in renamed]:
        problems.append(f"missing {', '.join(original_name(k, key_map) for k in missing)}")
    if unexpected := [key for key in state if rename(key, key_map) not in expected]:
        problems.append(f"unexpected {', '.join(unexpected)}")
    problems += [f"{original_name(key, key_map)} has shape {tuple(renamed[key].shape)}, "
                 f"expected {tuple(value.shape)}"
                 for key, value in expected.items() if key in renamed and renamed[key].shape != value.shape]
    if problems:
        raise ConfigError(f"model.pretrained={path} does not hold the released {network} weights: "
                          f"{'; '.join(problems)} (expected {expected_layout})")
    return renamed


def rename(key: str, key_map: dict[str, str]) -> str:
    """A released key under this module's name.

    Args:
        key: a key of the released state_dict.
        key_map: released key prefix -> this module's key prefix.

    Returns:
        The key with its first matching released prefix replaced; the key itself when none matches.
    """
    for old, new in key_map.items():
        if key.startswith(old):
            return new + key[len(old):]
    return key


def original_name(key: str, key_map: dict[str, str]) -> str:
    """This module's key under its released name (the inverse of `rename`), for messages.

    Args:
        key: a key of this module's state_dict.
        key_map: released key prefix -> this module's key prefix.

    Returns:
        The key with its first matching prefix of this module replaced by the released one; else the key itself.
    """
    for old, new in key_map.items():
        if key.startswith(new):
            return old + key[len(new):]
    return key


def original_layout(key_map: dict[str, str], expected: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The module's state_dict under the released keys: the layout a released file must have.

    Args:
        key_map: released key prefix -> this module's key prefix.
        expected: the module's own state_dict.

    Returns:
        {released key: tensor}.
    """
    return {original_name(key, key_map): value for key, value in expected.items()}


RELEASED = "released"  # model.pretrained=released: the authors' weights (beamsnet_weights.released_weights)


class BeamsNet(Estimator):
    """Shared plumbing: optional released weights, and `frozen` to evaluate them without training."""

    # released key prefix -> this module's key prefix
    KEY_MAP: dict[str, str] = {}

    def load_released(self, pretrained: str | None, frozen: bool) -> None:
        """Load released weights, and freeze them to be scored as released.

        Args:
            pretrained: a released state_dict file, "released" (the authors' file of this network, fetched and
                verified by models/beamsnet_weights.py), or None: the weights as initialised.
            frozen: take no training (not learnable: the run skips fit and scores the weights as released).

        Raises:
            ConfigError: a file that does not hold this network's released weights, or `frozen` without
                `pretrained` (a frozen network with random weights would be scored as it is).
            DataError: the released file cannot be fetched or does not match its pinned blob id.
        """
        if pretrained == RELEASED:  # the authors' own file for this network, so no path has to be written down
            from .beamsnet_weights import released_weights  # here: the fetcher pulls in the data layer (pandas)

            pretrained = str(released_weights(type(self).__name__))
        if pretrained:
            state = released_state_dict(pretrained, self.KEY_MAP, self.state_dict(), type(self).__name__)
            self.load_state_dict(state, strict=True)
        if frozen:
            if not pretrained:
                raise ConfigError(f"model.frozen=true for model={self.name} needs model.pretrained=<file> "
                                  "(or released, the authors' weights): "
                                  "a frozen network with random weights would be scored as it is")
            self.requires_grad_(False)  # not learnable: training.job skips fit and scores the weights as released


class BeamsNetV1(BeamsNet):
    """BeamsNetV1, inertial + DVL: v_hat = FC([MLP(dropout([conv(acc) || conv(gyro)])) || y_k]), variant I.

    - acc and gyro: the 100 raw IMU samples of the current DVL interval, each (3 axes x 100 samples), pass
      through ONE shared Conv1d(3 -> 6, kernel 2) + tanh, are flattened (6 x 99 each, acc first) and
      concatenated (1188), then dropout p = 0.2 and Linear 1188-512-256-64-2, with ReLU after every layer
      including the last one (as in the released code); the 2 features, then the 4 current measured
      beams y_k (this order, as in the released `column_stack((x, y))`), go to Linear(6 -> 3).
    - Inputs are raw, un-normalized (IMU in m/s^2 and rad/s, beams in m/s), as in BeamsNet: the released
      weights were trained on raw inputs, so any scaling would make them unusable, and scaling fitted on
      the data is not allowed inside the model. (The A-KIT specific force carries ~9.8 m/s^2 of gravity
      on z; the tanh after the conv absorbs it, as in the original.)
    - Dropout: the released code calls `F.dropout(x, p=0.2)` with its default training=True, so it is
      active even in eval mode and its test predictions are random. Here it is `nn.Dropout(0.2)`, active
      only while training, so validation and test are deterministic. (A deviation; it changes no weight.)
      It is also why `members=K` cannot stack its seeds into one vectorized model (members.py): each seed's
      dropout draws come from its own (seed, epoch) stream, so they train one after another instead.
    - Initialisation: kaiming_uniform_ on the Conv1d and Linear weights, PyTorch's default for biases,
      as in the released `initialize_weights`.
    - Why variant I only: the network needs the IMU window and all four current beams; under the beam
      outages of variant III the masked beams (zeros) would enter the last layer as measurements, and
      variant II has no IMU.

    Released weights (`pretrained=<file>`, the authors' BeamsNetV1.pkl, or "released" for it), key mapping
    released -> this module: `conv_layer.0.*` -> `imu_conv.*`, `ConvToFc.{0,2,4,6}.*` -> `imu_fc.{0,2,4,6}.*`,
    `FC_output.0.*` -> `output.*`; loaded strictly (all 12 tensors used, shapes checked).

    Args:
        imu_samples: raw IMU samples per DVL epoch (100 at 100 Hz).
        conv_channels: the shared Conv1d's output channels.
        kernel_size: its kernel.
        hidden: the MLP's layer widths after the flattened features.
        dropout: the dropout's p.
        pretrained: released weights (`load_released`).
        frozen: score the released weights without training.
    """

    variants = ("I",)
    name = "beamsnet_v1"
    inputs = frozenset({"imu_raw", "y"})
    KEY_MAP = {"conv_layer.0.": "imu_conv.", "ConvToFc.": "imu_fc.", "FC_output.0.": "output."}

    def __init__(self, imu_samples: int = 100, conv_channels: int = 6, kernel_size: int = 2,
                 hidden=(512, 256, 64, 2), dropout: float = 0.2, pretrained: str | None = None,
                 frozen: bool = False):
        super().__init__()
        self.imu_conv = nn.Conv1d(3, conv_channels, kernel_size)  # shared by accelerometer and gyroscope
        self.dropout = nn.Dropout(dropout)
        n_features = 2 * conv_channels * (imu_samples - kernel_size + 1)
        self.imu_fc = mlp((n_features, *hidden), nn.ReLU, last_activation=True)
        self.output = nn.Linear(hidden[-1] + 4, 3)
        init_like_released(self)
        self.load_released(pretrained, frozen)

    def why_not(self, variant: str) -> str:
        """It needs the IMU (not in variant II) and all four current beams (not in variant III)."""
        if variant == "II":
            return "it needs the IMU; the DVL-only BeamsNet is model=beamsnet_v2"
        return "it needs all four current beams; under variant III's outages use model=deeponet"

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, from the raw IMU window imu_raw and the current beams y."""
        imu = batch["imu_raw"].transpose(1, 2)  # (B, 6, 100): acc xyz, gyro xyz as channels
        acc, gyro = torch.tanh(self.imu_conv(imu[:, :3])), torch.tanh(self.imu_conv(imu[:, 3:]))
        features = self.imu_fc(self.dropout(torch.cat([acc.flatten(1), gyro.flatten(1)], dim=1)))
        return self.output(torch.cat([features, batch["y"]], dim=1))


class BeamsNetV2(BeamsNet):
    """BeamsNetV2, DVL only: v_hat = FC([y_k || MLP(conv(Y_{k-3..k-1}))]), variant II.

    - The T = 3 previous epochs' measured beams, arranged (T x 4) with the oldest epoch first, are a
      Conv1d input whose channels are the epochs and whose length is the 4 beams: Conv1d(3 -> 6, kernel 2)
      + tanh -> flatten 18 -> Linear 18-16 ReLU -> 16-2 ReLU; then [4 current beams y_k, 2 features]
      (current beams FIRST, as in the released `column_stack((x_current, y_feat))`) -> Linear(6 -> 3).
    - The previous epochs are `beams[:, -4:-1]` and the current one `beams[:, -1]` (= y_k), so the data
      window must be >= 4 (conf/model/beamsnet_v2.yaml sets data.window=4); a shorter one is a ConfigError.
    - Inputs are raw, un-normalized beams in m/s, as in BeamsNet (the released weights expect them; no
      statistics may be fitted inside the model). Initialisation as in the released code (kaiming_uniform_).
    - Why variant II only: it is the paper's DVL-only baseline (Table 5); with the IMU (variant I) the
      baseline is model=beamsnet_v1, and under variant III's outages masked beams would enter as zeros.

    Released weights (`pretrained=<file>`, the authors' BeamsNetV2.pkl, or "released" for it), key mapping
    released -> this module: `conv_layer.0.*` -> `beam_conv.*`, `FC_ConvToFc.{0,2}.*` -> `beam_fc.{0,2}.*`,
    `FC_output.0.*` -> `output.*`; loaded strictly (all 8 tensors used, shapes checked).

    Args:
        window: data.window, W epochs; at least past_epochs + 1.
        past_epochs: T, the previous epochs the convolution reads.
        conv_channels: the Conv1d's output channels.
        kernel_size: its kernel, along the beams.
        hidden: the MLP's layer widths after the flattened features.
        pretrained: released weights (`load_released`).
        frozen: score the released weights without training.

    Raises:
        ConfigError: a window shorter than past_epochs + 1.
    """

    variants = ("II",)
    name = "beamsnet_v2"
    inputs = frozenset({"beams"})
    KEY_MAP = {"conv_layer.0.": "beam_conv.", "FC_ConvToFc.": "beam_fc.", "FC_output.0.": "output."}

    def __init__(self, window: int, past_epochs: int = 3, conv_channels: int = 6, kernel_size: int = 2,
                 hidden=(16, 2), pretrained: str | None = None, frozen: bool = False):
        super().__init__()
        if window < past_epochs + 1:
            raise ConfigError(
                f"data.window={window}: model={self.name} needs the {past_epochs} previous epochs and the "
                f"current one, a window of at least {past_epochs + 1} (conf/model/beamsnet_v2.yaml sets "
                f"data.window={past_epochs + 1})"
            )
        self.past_epochs = past_epochs
        self.beam_conv = nn.Conv1d(past_epochs, conv_channels, kernel_size)  # channels = epochs, length = beams
        self.beam_fc = mlp((conv_channels * (4 - kernel_size + 1), *hidden), nn.ReLU, last_activation=True)
        self.output = nn.Linear(4 + hidden[-1], 3)
        init_like_released(self)
        self.load_released(pretrained, frozen)

    def why_not(self, variant: str) -> str:
        """It is the DVL-only baseline (variant I has BeamsNetV1) and needs all four beams (not in variant III)."""
        if variant == "I":
            return "it is the DVL-only baseline; with the IMU use model=beamsnet_v1"
        return "it needs all four beams at every epoch; under variant III's outages use model=deeponet"

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """v_hat (B, 3), m/s, from the current beams and the T previous epochs' beams."""
        past = batch["beams"][:, -self.past_epochs - 1 : -1]  # (B, T, 4), oldest first
        features = self.beam_fc(torch.tanh(self.beam_conv(past)).flatten(1))
        return self.output(torch.cat([batch["beams"][:, -1], features], dim=1))


def init_like_released(module: nn.Module) -> None:
    """kaiming_uniform_ on every Conv1d and Linear weight, as the released `initialize_weights`.

    Args:
        module: the network, initialised in place (biases keep PyTorch's default).
    """
    for m in module.modules():
        if isinstance(m, nn.Conv1d | nn.Linear):
            nn.init.kaiming_uniform_(m.weight)
