"""Settings of the teleop-replay model (``stagegym rewards fit teleop-replay`` makes one flag per field)."""

from __future__ import annotations

from dataclasses import dataclass

MODEL_FORMAT = "stagegym-teleop-replay"
MODEL_VERSION = 1
#: the motor signals a row holds: 12 arm joint angles (rad) and 2 finger openings (m), the state's first terms
MOTORS = 14


@dataclass
class TeleopConfig:
    """How the DCAE and the TDNN are shaped and trained, and how online generation runs.

    The cloth-folding paper's shapes (Table I: conv 3-32-64-128-256, fullBN 1000-50-1000, deconv back;
    Table II: a 4480-wide window, 70 steps of 50 image features + 14 motors, halving to a 150-wide middle)
    are scaled to 64x64 frames, ~60-step demonstrations and two CPU cores: four stride-2 convs as in the
    paper with half its widths (16-32-64-128, down to a 4x4 map), fullBN 256-20-256 for 1000-50-1000, and a
    TDNN window of ``window`` steps of ``features + 14`` values (16 x 34 = 544 wide) with the paper's layer
    ratios: in, in, in/2, in/4, ``tdnn_middle``, mirrored (544-544-272-136-48-136-272-544-544).

    Attributes:
        size: frames are resized to ``size x size`` (the demonstrations' own size when equal).
        channels: conv widths of the DCAE encoder (the decoder mirrors them).
        hidden: width of the fully connected layers around the DCAE's middle.
        features: image features per frame (the DCAE's middle).
        window: steps in the TDNN's window (the paper: 70 of ~700-step sequences; here 16 of ~60: on held-out
            seeds 8 steps stalled mid-carry more often, 24 did no better and trains twice as long).
        tdnn_middle: width of the TDNN's middle layer.
        stride: demonstrations are subsampled by this many steps (2: the paper's speed-up mode).
        predictions: predictions per executed command (2 with ``stride=2``: "predict twice, execute once").
        dcae_steps, tdnn_steps: Adam steps; dcae_batch, tdnn_batch: mini-batch sizes (the paper: 50k and 70k
            steps of 200 and 250 on a GPU; with a 16-step window 12k TDNN steps grabbed and folded in 15/18
            held-out trials, 6k in 10/12).
        lr: Adam learning rate; dcae_beta1, tdnn_beta1: Adam's beta1 (the paper: 0.75 and 0.7).
        lr_schedule: ``"constant"`` (the paper's plain Adam) or ``"cosine"`` (the rate falls to 0 over the steps,
            so the net kept is not wherever the last noisy mini-batches left it).
        input_noise: Gaussian noise (in standardised units) added to the TDNN's inputs while training, so
            closed-loop generation, whose inputs drift from the demonstrations, stays on the learned motion.
        colour_jitter: share of training frames whose colour channels are permuted and saturation and
            brightness changed (the DCAE and the TDNN's features), so a cloth of an unseen colour still
            reads as a cloth.
        next_weight: extra weight of the window's newest row (the prediction) in the TDNN loss; with a
            ``horizon`` above 1, of the ``horizon`` future rows (their mean error).
        horizon: future rows the TDNN predicts (a chunk of commands): the window's last ``horizon`` rows hold
            copies of the newest observed one, the TDNN reconstructs them as the next ``horizon`` steps and the
            first of them is executed (1: the paper's next step only). The window keeps ``window`` rows in all,
            so ``window - horizon`` of them are observed rows (15 of 16 with ``horizon`` 1).
        binary_grip: execute each hand's predicted opening as fully closed (below half open) or fully open, as the
            operator commands a hand, instead of as a finger position target (a prediction between the two,
            e.g. 19 mm while carrying, holds the cloth loosely); a decoding of the prediction, not trained.
        ensemble: TDNNs fitted from different initialisations and mini-batch draws on the same windows, their
            reconstructions averaged (1: the paper's single network). Closed-loop generation compounds one
            network's idiosyncratic errors; an average of a few cancels part of them.
        w_imitation, w_progress: weights of the reward's two terms; gamma: discount of the progress term.
        neighbours: demonstration rows averaged for the progress estimate.
        seed: initialisation and sampling; max_seconds: stop each network's training after this long.
    """

    size: int = 64
    channels: tuple[int, ...] = (16, 32, 64, 128)
    hidden: int = 256
    features: int = 20
    window: int = 16
    tdnn_middle: int = 48
    stride: int = 1
    predictions: int = 1
    dcae_steps: int = 1500
    tdnn_steps: int = 12000
    dcae_batch: int = 64
    tdnn_batch: int = 128
    lr: float = 1e-3
    dcae_beta1: float = 0.75
    tdnn_beta1: float = 0.7
    lr_schedule: str = "constant"
    input_noise: float = 0.05
    colour_jitter: float = 0.5
    next_weight: float = 4.0
    horizon: int = 1
    binary_grip: bool = False
    ensemble: int = 1
    w_imitation: float = 0.1
    w_progress: float = 1.0
    gamma: float = 0.99
    neighbours: int = 5
    seed: int = 0
    max_seconds: float | None = None

    def validate(self) -> None:
        """Raise ValueError naming the field that is out of range."""
        if self.size not in (32, 64, 96, 112, 128) or self.size % 2 ** len(self.channels):
            raise ValueError(f"TeleopConfig.size must be 32, 64, 96, 112 or 128 and divisible by 2**len(channels); got {self.size}.")
        if not 1 <= len(self.channels) <= 5 or any(c < 1 or c > 512 for c in self.channels):
            raise ValueError(f"TeleopConfig.channels must be 1-5 widths in 1-512; got {self.channels}.")
        for name, lo, hi in (("hidden", 1, 4096), ("features", 1, 512), ("window", 2, 200), ("tdnn_middle", 1, 4096),
                             ("stride", 1, 8), ("predictions", 1, 8), ("dcae_steps", 0, 10**7), ("tdnn_steps", 1, 10**7),
                             ("dcae_batch", 1, 10**5), ("tdnn_batch", 1, 10**5), ("neighbours", 1, 1000), ("ensemble", 1, 16), ("horizon", 1, 16)):  # fmt: skip
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise ValueError(f"TeleopConfig.{name} must be in [{lo}, {hi}]; got {value}.")
        if not self.lr > 0 or not 0 <= self.dcae_beta1 < 1 or not 0 <= self.tdnn_beta1 < 1:
            raise ValueError(f"TeleopConfig: lr must be > 0 and the betas in [0, 1); got {self.lr}, {self.dcae_beta1}, {self.tdnn_beta1}.")
        if self.horizon >= self.window:
            raise ValueError(f"TeleopConfig.horizon must be below window ({self.window}), so one observed row is left; got {self.horizon}.")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"TeleopConfig.lr_schedule must be 'constant' or 'cosine'; got {self.lr_schedule!r}.")
        if self.input_noise < 0 or not 0 <= self.colour_jitter <= 1 or self.next_weight < 0:
            raise ValueError("TeleopConfig: input_noise and next_weight must be >= 0 and colour_jitter in [0, 1].")
        if self.w_imitation < 0 or self.w_progress < 0 or not 0 < self.gamma <= 1:
            raise ValueError("TeleopConfig: the reward weights must be >= 0 and gamma in (0, 1].")

    @property
    def row(self) -> int:
        """Values per step of the TDNN's window: image features and motor signals."""
        return self.features + MOTORS

    def tdnn_widths(self) -> list[int]:
        """The TDNN's layer widths, input to output (the paper's Table II ratios)."""
        n = self.window * self.row
        down = [n, n, max(n // 2, self.tdnn_middle), max(n // 4, self.tdnn_middle), self.tdnn_middle]
        return down + down[-2::-1]


__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "MOTORS", "TeleopConfig"]
