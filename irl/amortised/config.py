"""Settings of the amortised posterior, one frozen dataclass whose field docstrings are the
command line's help (``python -m irl.infer --amortised KEY=VALUE``)."""

from __future__ import annotations

from dataclasses import dataclass

from irl.amortised.features import QUANTILE_LEVELS

__all__ = ["AmortisedConfig"]


@dataclass(frozen=True)
class AmortisedConfig:
    """Settings of the amortised posterior."""

    features: str = "quantiles"
    """What is matched: ``"quantiles"`` (indicators at the design's quantiles of every
    sub-reward's return) or ``"returns"`` (the mean return vector)."""
    levels: tuple[float, ...] = QUANTILE_LEVELS
    """Quantile levels of the indicator features."""
    smoother: str = "auto"
    """m(w) between design points: ``"auto"`` (the lowest polynomial degree from 3 to
    ``max_degree`` whose lack of fit is within chance, else straight lines between the
    design points for K = 2), ``"poly"`` (the model's degree) or ``"linear"``."""
    max_degree: int = 6
    """Highest polynomial degree ``"auto"`` tries."""
    interval: str = "hpd"
    """Credible intervals: ``"hpd"`` (the shortest interval holding ``level``: the highest
    posterior density one for a one-peaked posterior) or ``"equal-tailed"``."""
    divisions: int | None = None
    """Lattice divisions of the posterior's support for K <= 3 (default 200 for K = 2, a
    step of 0.005, about a tenth of the narrowest posterior sd measured; 60 for K = 3)."""
    samples: int = 4096
    """Support points drawn uniformly on the simplex for K > 3."""
    refine: bool = True
    """K > 3: refine every player's posterior around its peak (:mod:`irl.amortised.refine`): the
    uniform support alone is far coarser than a well-identified posterior."""
    epsilon_step: float = 0.025
    """With response models at two or more rates of random actions (the sampling policy
    counts as rate 0), the rate is read continuously between them on this grid
    (:func:`epsilon_axis`); 0 keeps only the simulated rates."""
    epsilon_prior: str = "uniform"
    """Prior over the rate axis (:func:`epsilon_axis`): ``"uniform"`` (the axis is one kind
    of player, spread evenly over its rates) or ``"spike"`` (rate 0, the policy itself, and
    the rates above it are two kinds, one share each). Chosen on the validation populations
    of ``benchmarks/validate_policy.py`` (seeds 100, 101): the lower MAE on greedy and
    random-acting players, and every coverage in 0.90-0.97."""
    refine_samples: int = 1024
    """K > 3: importance-sampling points per player and rationality level of the refinement."""
    level: float = 0.9
    """Credible level of the intervals."""
    covariance: str = "sandwich"
    """``"sandwich"`` (each player's own spread, floored by the model's) or ``"pooled"``."""
    floor: str = "pooled"
    """Floor of the sandwich: ``"pooled"`` (S averaged over the design) or ``"local"`` (S(w)
    averaged over a first pass's posterior: a second pass, and no better calibrated on the
    validation populations)."""
    prior_episodes: float = 4.0
    """nu0: episodes' worth of the model's covariance the player's own is shrunk towards."""
    misfit: str = "scale"
    """``"scale"``: flatten the likelihood of a player whose moments no w reproduces by their
    misfit ratio (min distance / its degrees of freedom, at least 1); ``"none"``."""
    model_error: bool = True
    """Add the response model's estimation error of m(w) to every player's covariance."""
    model_error_at: str = "mean"
    """``"mean"``: that error averaged over the support, one covariance per player (a single
    matrix product per player, what a million players need); ``"local"``: the error at each
    w of a lattice (K <= 3), with the Gaussian's log-determinant (P x M x D^2 work: for
    populations of hundreds with few features; the straight-line smoother's error is twice
    as large at a design point as between two). Navigation uses ``"local"``."""
    wide_width: float = 0.5
    """A player is flagged ``wide`` when an interval is wider than this."""
    chunk: int = 8192
    """Players per batch: memory is about 6 x chunk x support points x 8 bytes."""
    seed: int = 0
    """Seed of the K > 3 support points."""

    def __post_init__(self) -> None:
        if self.features not in ("quantiles", "returns"):
            raise ValueError(f"features must be 'quantiles' or 'returns', got {self.features!r}")
        if self.smoother not in ("auto", "poly", "linear"):
            raise ValueError(f"smoother must be 'auto', 'poly' or 'linear', got {self.smoother!r}")
        if self.interval not in ("hpd", "equal-tailed"):
            raise ValueError(f"interval must be 'hpd' or 'equal-tailed', got {self.interval!r}")
        if self.misfit not in ("scale", "none"):
            raise ValueError(f"misfit must be 'scale' or 'none', got {self.misfit!r}")
        if self.covariance not in ("sandwich", "pooled"):
            raise ValueError(f"covariance must be 'sandwich' or 'pooled', got {self.covariance!r}")
        if self.floor not in ("local", "pooled"):
            raise ValueError(f"floor must be 'local' or 'pooled', got {self.floor!r}")
        if not 0 < self.level < 1:
            raise ValueError(f"level must lie in (0, 1), got {self.level}")
        if self.chunk < 1 or self.samples < 2 or self.prior_episodes < 0:
            raise ValueError("chunk >= 1, samples >= 2 and prior_episodes >= 0 are required")
        if self.epsilon_prior not in ("spike", "uniform"):
            raise ValueError(f"epsilon_prior must be 'spike' or 'uniform', got "
                             f"{self.epsilon_prior!r}")  # fmt: skip
        if self.model_error_at not in ("mean", "local"):
            raise ValueError(f"model_error_at must be 'mean' or 'local', got "
                             f"{self.model_error_at!r}")  # fmt: skip
        if not 0.0 <= self.epsilon_step < 1.0:
            raise ValueError(f"epsilon_step must lie in [0, 1), got {self.epsilon_step}")
        if self.refine_samples < 16:
            raise ValueError(f"refine_samples must be >= 16, got {self.refine_samples}")
