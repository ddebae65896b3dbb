"""What the two token models' training tasks share: the latent transformer (:mod:`.transformer_task`) and the
completion transformer (:mod:`.completion_task`) both learn code sequences of one token set.

:class:`TokenTask` holds the token sets, the datasets of the train / val splits, the corruption of inputs in
training only, and the checkpoint's ``task_state`` (the VQUDF checkpoint the tokens came from, which `sample`
and `complete` check, and which a resume must match). :func:`resolve_token_config` is the shared config
step (a preset, a file, a dict or the run's own ``config.yaml`` when resuming).
"""
from __future__ import annotations

import math
from pathlib import Path

from ..config import ConfigError, config_to_dict, load_config
from ..data.tokens import TokenError, TokenSet
from .loop import TrainTask, seed_everything


class TokenTask(TrainTask):
    """A task over the code sequences of ``token_sets`` (split -> TokenSet, the full shapes' tokens);
    ``datasets``: split -> torch Dataset of batches for :meth:`sequence_loss`. Subclasses set ``kind`` and
    build ``self.model`` in :meth:`build_model`."""

    curve_keys = ("perplexity",)

    def __init__(self, cfg, token_sets: dict[str, TokenSet], datasets: dict, tokens_dir):
        seed_everything(cfg.train.seed)  # before building the model: the same init every run
        self.cfg, self.token_sets, self.datasets, self.tokens_dir = cfg, token_sets, datasets, Path(tokens_dir)
        self.model = self.build_model()

    def build_model(self):
        raise NotImplementedError

    def sequence_loss(self, model, batch, keep: float):
        """Scalar next-token cross-entropy (nats per token) of the batch; ``keep``: share of input codes kept."""
        raise NotImplementedError

    def train_dataset(self):
        return self.datasets["train"]

    def val_dataset(self):
        val = self.datasets.get("val")
        return val if val is not None and len(val) else None

    def loss(self, model, batch):
        training = getattr(model, "module", model).training
        keep = self.cfg.model.keep if training else 1.0  # corruption only while training
        loss = self.sequence_loss(model, batch, keep)
        return loss, {"perplexity": math.exp(min(float(loss.detach()), 50.0))}

    def config_dict(self) -> dict:
        return config_to_dict(self.cfg)

    def state_dict(self) -> dict:
        ts = self.token_sets["train"]
        return {"tokens_dir": str(self.tokens_dir.resolve()), "vqudf_sha256": ts.vqudf_sha256,
                "vqudf_checkpoint": ts.vqudf_checkpoint, "codebook_size": ts.codebook_size,
                "grid_size": ts.grid_size, "n_train": len(self.datasets["train"])}

    def load_state_dict(self, state: dict) -> None:
        sha, ts = state.get("vqudf_sha256"), self.token_sets["train"]
        if sha and sha != ts.vqudf_sha256:
            raise TokenError(f"{ts.path}: cannot resume: the run was trained on tokens of VQUDF {sha[:16]}..., "
                             f"this token set is from {ts.vqudf_sha256[:16]}...")


def resolve_token_config(config_cls, config, out_dir, resume: bool, overrides=None):
    """-> (config_cls instance, the name to cite in errors). ``config``: a preset name, a YAML path, a dict,
    a ``config_cls``, or None when resuming (then ``RUN/config.yaml``)."""
    if config is None:  # resuming: reuse the run's own config
        if not (resume and (Path(out_dir) / "config.yaml").exists()):
            raise ConfigError("no config given (and no RUN/config.yaml to resume from)")
        config = Path(out_dir) / "config.yaml"
    cfg = load_config(config_cls, config_to_dict(config) if isinstance(config, config_cls) else config, overrides)
    return cfg, str(config) if isinstance(config, (str, Path)) else "the config"
