"""Presets that say what they are (paper / authors / recommended), the one-way import rule of models/, the
quantizer's data init at batch 1 and its sync-free statistics, and the GPU check's code paths (on CPU)."""
from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import logging
import re
import sys
from pathlib import Path

import pytest
import torch

from fullformer.config import ConfigError, list_presets, load_config, preset_path
from fullformer.models.quantizer import VectorQuantizer
from fullformer.runs import GPTConfig, VQUDFConfig, fill_from_tokens

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "fullformer" / "models"


# --- the one-way rule: models/ imports torch, frame, its own files (and the standard library) ---------------

STDLIB = {"__future__", "math", "dataclasses", "typing", "logging", "functools", "itertools", "collections"}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(level, module) of every import in a file, including imports inside functions."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(0, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.module:
                out.append((node.level, node.module))
            else:  # from .. import frame
                out += [(node.level, a.name) for a in node.names]
    return out


def _allowed(level: int, module: str) -> bool:
    if level == 0:
        top = module.split(".")[0]
        return top == "torch" or top in STDLIB or module == "fullformer.frame" or module.startswith("fullformer.models")
    if level == 1:
        return True  # .sibling: a models/ file
    return level == 2 and module == "frame"  # ..frame


def test_models_import_only_torch_frame_and_themselves():
    files = sorted(MODELS.glob("*.py"))
    assert {"vqudf.py", "gpt.py", "quantizer.py", "ifnet.py", "decoder.py"} <= {f.name for f in files}
    bad = {}
    for f in files:
        wrong = [f"{'.' * lvl}{mod}" for lvl, mod in _imports(f) if not _allowed(lvl, mod)]
        if wrong:
            bad[f.name] = wrong
    assert not bad, bad
    # the check itself can fail: the old arrow back up (models -> train) is caught
    assert not _allowed(2, "train.loop") and not _allowed(0, "fullformer.config") and not _allowed(2, "config")


def _runs_a_model(level: int, module: str) -> bool:
    """An import by a data/ file of what loads or runs a model (models/, run loading, encoding)."""
    name = module if level == 0 else "fullformer." + module if level == 2 else ""
    return name.startswith(("fullformer.models", "fullformer.encode", "fullformer.runs"))


def test_run_loading_and_encoding_live_above_models():
    import fullformer.data.hulls as hulls
    import fullformer.data.tokens as tokens
    import fullformer.models.gpt as gpt
    import fullformer.models.vqudf as vqudf

    assert not hasattr(tokens, "encode_cache") and not hasattr(vqudf, "load_vqudf") and not hasattr(gpt, "load_gpt")
    assert not hasattr(hulls, "encode_hulls")
    files = sorted((ROOT / "fullformer" / "data").glob("*.py"))
    assert {"tokens.py", "hulls.py", "cache.py"} <= {f.name for f in files}
    bad = {f.name: [f"{'.' * lvl}{mod}" for lvl, mod in _imports(f) if _runs_a_model(lvl, mod)] for f in files}
    assert not any(bad.values()), bad
    # the check itself can fail: the old arrows (data -> runs, data -> models) are caught
    assert _runs_a_model(2, "runs") and _runs_a_model(2, "models.vqudf") and _runs_a_model(0, "fullformer.encode")


# --- presets ------------------------------------------------------------------------------------------------

def _yaml_text(kind: str, name: str) -> str:
    return preset_path(kind, name).read_text()


def test_every_paper_value_names_its_source():
    """Every value line of the paper presets carries a source tag ([paper], [NDF], [standard], ...) or says
    it is unused: the preset cannot quietly mix in choices that are not the paper's."""
    for kind in ("vqudf", "gpt"):
        for line in _yaml_text(kind, "paper").splitlines():
            if line.startswith("#") or not line.strip() or line.rstrip().endswith(":"):
                continue
            assert re.search(r"#\s*(\[(paper|NDF|standard|toolkit)\]|unused)", line), (kind, line)


def test_paper_presets_hold_only_the_papers_choices():
    v = load_config(VQUDFConfig, "paper")
    q = v.model.quantizer
    assert (q.codebook_size, q.code_dim, v.model.grid_size) == (8192, 512, 16)
    assert q.beta == 1.0 and v.loss.vq_weight == 1.0  # both VQ terms weight 1 (the paper's loss)
    assert q.init == "random" and not q.restart_dead and not q.ema  # no k-means, no restarts
    assert (v.loss.kind, v.train.lr, v.train.batch_size) == ("l2", 1e-6, 1)
    assert v.model.input_resolution is None  # declared by the cache
    g = load_config(GPTConfig, "paper").model
    assert g.keep == 1.0 and (g.n_layer, g.n_head) == (12, 8)  # plain maximum likelihood
    assert g.codebook_size is None and g.grid_size is None and g.block_size is None  # from the token set
    assert load_config(GPTConfig, "paper").train.lr == 4.5e-6


def test_authors_and_recommended_differ_from_paper_as_documented():
    a = load_config(VQUDFConfig, "authors")
    assert (a.model.input_resolution, a.model.grid_size) == (32, 8)
    assert (a.model.quantizer.codebook_size, a.model.quantizer.code_dim) == (6144, 128)
    assert a.model.encoder.scales == [0, 1, 2, 3, 4] and (a.loss.kind, a.loss.clamp, a.loss.reduction) == ("l1", 0.1, "sum")
    ga = load_config(GPTConfig, "authors").model
    assert (ga.keep, ga.n_embd, ga.block_size) == (0.3, 1024, 1024)
    r = load_config(VQUDFConfig, "recommended")
    rq = r.model.quantizer
    assert r.train.lr == 1e-4 and rq.init == "kmeans" and rq.restart_dead
    assert rq.min_init_vectors >= 2 * rq.codebook_size and rq.buffer_size >= rq.min_init_vectors
    # the notes table lists every preset
    notes = (ROOT / "docs" / "presets.md").read_text()
    for kind in ("vqudf", "gpt"):
        for name in list_presets(kind):
            assert f"`{kind}/{name}`" in notes, (kind, name)


def test_dataset_and_grid_ablation_presets():
    for name in ("planes", "chairs"):
        cfg = load_config(VQUDFConfig, name)
        assert cfg.model.input_resolution == 32 and cfg.model.grid_size == 16
    for k in (8, 16, 64):
        cfg = load_config(VQUDFConfig, f"grid-{k}")
        paper = load_config(VQUDFConfig, "paper")
        assert cfg.model.grid_size == k
        assert cfg.model.quantizer == paper.model.quantizer and cfg.train == paper.train  # only K differs


def test_fill_from_tokens_declares_values_once():
    cfg = fill_from_tokens(load_config(GPTConfig, "cpu-small"), 64, 8)
    assert (cfg.model.codebook_size, cfg.model.grid_size, cfg.model.block_size) == (64, 8, 514)
    with pytest.raises(ConfigError, match=r"model\.grid_size=4, but the token set has grid_size 8"):
        fill_from_tokens(load_config(GPTConfig, "cpu-small", ["model.grid_size=4"]), 64, 8)
    with pytest.raises(ConfigError, match="block_size"):  # the authors' 1024 context cannot hold K = 16
        fill_from_tokens(load_config(GPTConfig, "authors"), 8192, 16)


# --- quantizer: data init gathered over batches, statistics without host syncs ------------------------------

def _clustered(n_vectors: int, dim: int = 4, n_centres: int = 16, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    centres = torch.randn(n_centres, dim, generator=g) * 5
    pick = torch.randint(n_centres, (n_vectors,), generator=g)
    return centres, centres[pick] + 0.05 * torch.randn(n_vectors, dim, generator=g)


def _batch1(z: torch.Tensor) -> torch.Tensor:
    """(8, D) vectors -> a batch-1 grid (1, D, 2, 2, 2)."""
    return z.t().reshape(1, z.shape[1], 2, 2, 2)


def test_kmeans_init_gathers_vectors_over_batches_at_batch_1():
    torch.manual_seed(0)
    _, data = _clustered(8 * 8)
    vq = VectorQuantizer(16, 4, init="kmeans", restart_dead=False, buffer_size=256).train()
    random_init = vq.codebook.detach().clone()
    for i in range(3):  # 8 vectors per call; 2 x 16 = 32 are needed: nothing happens for 3 calls
        vq(_batch1(data[8 * i:8 * i + 8]))
        assert not bool(vq.initialized) and torch.equal(vq.codebook.detach(), random_init)
    vq(_batch1(data[24:32]))
    assert bool(vq.initialized)
    # k-means on the 32 gathered vectors: the codes fit the data far better than the random init (+-1/16
    # around 0), and no two codes are jittered copies (what an init from 8 vectors for 16 codes gives)
    codes = vq.codebook.detach()
    err = float(torch.cdist(data[:32], codes).min(1).values.mean())
    assert err < 0.3 * float(torch.cdist(data[:32], random_init).min(1).values.mean()), err
    pair = torch.cdist(codes, codes) + 1e9 * torch.eye(16)
    assert float(pair.min()) > 1e-2
    # at batch 1, the same quantizer initialised on the first call only (the old behaviour) duplicates codes
    early = VectorQuantizer(16, 4, init="kmeans", restart_dead=False, init_vectors=8).train()
    early(_batch1(data[:8]))
    assert float((torch.cdist(early.codebook.detach(), early.codebook.detach()) + 1e9 * torch.eye(16)).min()) < 1e-2


def test_init_that_cannot_gather_enough_warns(caplog):
    torch.manual_seed(0)
    _, data = _clustered(8 * 4)
    with caplog.at_level(logging.WARNING, logger="fullformer.models.quantizer"):
        vq = VectorQuantizer(16, 4, init="kmeans", restart_dead=False, init_max_batches=2).train()
        before = vq.codebook.detach().clone()
        vq(_batch1(data[:8]))
        vq(_batch1(data[8:16]))  # deadline: 16 vectors == 16 codes -> k-means on what there is
    assert bool(vq.initialized) and not torch.equal(vq.codebook.detach(), before)
    assert any("only 16 of 32" in r.message for r in caplog.records)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="fullformer.models.quantizer"):
        vq = VectorQuantizer(64, 4, init="data", restart_dead=False, init_max_batches=1).train()
        before = vq.codebook.detach().clone()
        vq(_batch1(data[:8]))  # 8 vectors for 64 codes: keep the random init
    assert bool(vq.initialized) and torch.equal(vq.codebook.detach(), before)
    assert any("keeping the random init" in r.message for r in caplog.records)


def test_quantizer_statistics_are_tensors_and_need_no_host_sync(monkeypatch):
    torch.manual_seed(0)
    _, data = _clustered(512)
    z = data.t().reshape(1, 4, 8, 8, 8)
    vq = VectorQuantizer(16, 4, init="kmeans", restart_dead=True, restart_every=3).train()
    vq(z)  # the init (k-means) may sync, and so may the dead-code check every restart_every calls

    def refuse(*args, **kwargs):
        raise AssertionError("host sync in a training step")

    for name in ("item", "tolist", "__bool__", "__int__", "__float__", "__index__"):
        monkeypatch.setattr(torch.Tensor, name, refuse)
    _, _, _, stats = vq(z)  # calls 1 and 2 after the check: no read-back
    monkeypatch.undo()
    assert set(stats) == {"codebook_loss", "commitment_loss", "perplexity", "batch_usage", "restarted"}
    assert all(torch.is_tensor(v) and v.dim() == 0 and not v.requires_grad for v in stats.values())
    assert 1.0 <= float(stats["perplexity"]) <= 16.0 and 0.0 < float(stats["batch_usage"]) <= 1.0


def test_quantizer_counters_survive_a_state_dict_round_trip():
    torch.manual_seed(0)
    _, data = _clustered(8 * 8)
    vq = VectorQuantizer(16, 4, init="kmeans", restart_dead=True, restart_every=3, buffer_size=40).train()
    for i in range(6):
        vq(_batch1(data[8 * i:8 * i + 8]))
    fresh = VectorQuantizer(16, 4, init="kmeans", restart_dead=True, restart_every=3, buffer_size=40).train()
    fresh.load_state_dict(vq.state_dict())
    mirrors = ("_initialized", "_calls_since_check", "_recent_ptr", "_recent_filled", "_init_calls")
    assert [getattr(fresh, m) for m in mirrors] == [getattr(vq, m) for m in mirrors]
    assert fresh._initialized and fresh._recent_filled == 40 and fresh._recent_ptr == 48 % 40
    # and both continue identically
    torch.manual_seed(1)
    a = vq(_batch1(data[48:56]))[1]
    torch.manual_seed(1)
    b = fresh(_batch1(data[48:56]))[1]
    assert torch.equal(a, b) and torch.equal(vq.codebook, fresh.codebook)


# --- the GPU check runs its code paths on CPU ------------------------------------------------------------------

def _gpu_check():
    spec = importlib.util.spec_from_file_location("gpu_check", ROOT / "benchmarks" / "gpu_check.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gpu_check"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_gpu_check_quick_on_cpu_and_a_failing_section_does_not_stop_the_rest(monkeypatch, capsys):
    """The sections' own process (what each child runs) on CPU at --quick sizes: a section that runs out of
    memory is a FAILED row and the sections after it still run and measure."""
    gc = _gpu_check()

    def out_of_memory(ctx, batch):
        raise RuntimeError(f"CUDA out of memory. Tried to allocate 9 GiB (batch {batch})")

    monkeypatch.setattr(gc, "gpt_steps", out_of_memory)
    names = ["VQUDF paper batch 1", "VQUDF recommended batch 1", "GPT paper batch 1", "GPT paper batch 4",
             "GPT sampling", "extraction", "CD metrics"]
    gc.child_main(names, "cpu", quick=True, preset="cpu-small", train_seconds=0.0)
    events = [json.loads(ln[len(gc.CHILD_TAG):]) for ln in capsys.readouterr().out.splitlines()
              if ln.startswith(gc.CHILD_TAG)]
    rows = [e["row"] for e in events if e["event"] == "row"]
    assert [r["name"] for r in rows] == names
    failed = [r for r in rows if r["status"] != "ok"]
    assert [r["setting"] for r in failed] == ["GPT paper batch 1", "GPT paper batch 4"]
    assert all(r["status"] == "FAILED: out of memory" for r in failed)
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) == 5 and all(r["value"] is not None and r["value"] > 0 for r in ok), ok
    device = next(e for e in events if e["event"] == "device")
    table = gc.format_table(rows, device, quick=True)
    assert table.count("\n| ") == len(rows) + 1 and "FAILED: out of memory" in table
