"""The repository's shape, checked from its source: the one-way import rules of the README's architecture
section (from every import of every module, at module level and inside functions), and the preset headers
that say where every value comes from."""
from __future__ import annotations

import ast
import functools
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

from fullformer.config import list_presets, preset_path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fullformer", "curation", "blender_scripts")
STDLIB = set(sys.stdlib_module_names) | {"__future__"}


# --- the import graph ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Import:
    """One import statement: the importing module, the absolute name it imports, where it stands."""
    importer: str   # dotted module name, e.g. "fullformer.data.tokens"
    imported: str   # absolute dotted name, e.g. "fullformer.checkpoint" (relative imports resolved)
    line: int
    in_function: bool

    def __str__(self) -> str:
        where = "inside a function" if self.in_function else "at module level"
        return f"{self.importer} -> {self.imported} (line {self.line}, {where})"


def module_name(path: Path) -> str:
    """Dotted module name of a file under ROOT (``fullformer/data/__init__.py`` -> ``fullformer.data``)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_project_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _resolve(importer: str, is_package: bool, level: int, module: str | None) -> str:
    """Absolute name of ``from <level dots><module> import ...`` written in ``importer``."""
    if level == 0:
        return module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    if not base:
        raise ValueError(f"{importer}: relative import beyond the top package (level {level})")
    return ".".join(base + ([module] if module else []))


def imports_in_source(source: str, importer: str, is_package: bool = False) -> list[Import]:
    """Every import of one module's source: ``import x``, ``from x import y`` (``x.y`` too when it is a
    module), relative imports resolved, and ``importlib.import_module`` / ``__import__`` with a constant name;
    module-level and function-level alike."""
    tree = ast.parse(source)
    in_function: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            in_function.update(id(n) for n in ast.walk(node) if n is not node)
    out = []

    def add(name: str, node: ast.AST) -> None:
        out.append(Import(importer, name, node.lineno, id(node) in in_function))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(importer, is_package, node.level, node.module)
            # `from .. import frame` imports the module fullformer.frame; `from .cache import load_entry` a name
            # of fullformer.data.cache
            modules = [f"{base}.{a.name}" for a in node.names if is_project_module(f"{base}.{a.name}")]
            if len(modules) < len(node.names):
                add(base, node)
            for name in modules:
                add(name, node)
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            if name in ("import_module", "__import__"):
                add(_resolve(importer, is_package, len(node.args[0].value) - len(node.args[0].value.lstrip(".")),
                             node.args[0].value.lstrip(".") or None), node)
    return out


def project_files() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py") if "__pycache__" not in p.parts)


@functools.lru_cache(maxsize=1)
def import_graph() -> tuple[Import, ...]:
    """Every import of every module of the three packages (parsed once per test session)."""
    out = []
    for path in project_files():
        out += imports_in_source(path.read_text(), module_name(path), path.name == "__init__.py")
    return tuple(out)


def _under(name: str, *prefixes: str) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _top(name: str) -> str:
    return name.split(".")[0]


# --- the rules (README, "Architecture"): each takes one import and says whether it breaks the rule ----------

def curation_imports_only_fullformer(imp: Import) -> bool:
    """curation builds on fullformer and on nothing else of the repository (not benchmarks, tests, scripts)."""
    return _under(imp.importer, "curation") and _top(imp.imported) not in ("fullformer", "curation") \
        and (is_project_module(imp.imported) or _top(imp.imported) in ("benchmarks", "tests", "scripts"))


def fullformer_never_imports_curation(imp: Import) -> bool:
    """The library never imports curation; only the top floor (fullformer/demo/) and the CLIs call both."""
    return _under(imp.importer, "fullformer") and not _under(imp.importer, "fullformer.demo", "fullformer.cli") \
        and _under(imp.imported, "curation")


def models_import_only_torch_frame_and_models(imp: Import) -> bool:
    """models/ imports only torch, fullformer.frame, its own files and the standard library."""
    if not _under(imp.importer, "fullformer.models"):
        return False
    return not (_top(imp.imported) in STDLIB | {"torch"}
                or _under(imp.imported, "fullformer.models") or imp.imported == "fullformer.frame")


def data_and_runs_never_import_train(imp: Import) -> bool:
    """data/ and runs.py sit below training: they never import train/."""
    return _under(imp.importer, "fullformer.data", "fullformer.runs") and _under(imp.imported, "fullformer.train")


def checkpoint_imports_only_fileio(imp: Import) -> bool:
    """The checkpoint format needs only fileio (plus torch, numpy and the standard library)."""
    if imp.importer != "fullformer.checkpoint":
        return False
    return not (_top(imp.imported) in STDLIB | {"torch", "numpy"} or imp.imported == "fullformer.fileio")


def blender_scripts_import_neither_package(imp: Import) -> bool:
    """Scripts that run inside Blender's Python talk JSON / npz: they import neither fullformer nor curation."""
    return _under(imp.importer, "blender_scripts") and _top(imp.imported) in ("fullformer", "curation")


def metrics_never_import_train_or_models(imp: Import) -> bool:
    """Metrics score point clouds: they never import train/ or models/."""
    return _under(imp.importer, "fullformer.metrics") and _under(imp.imported, "fullformer.train", "fullformer.models")


RULES = [curation_imports_only_fullformer, fullformer_never_imports_curation,
         models_import_only_torch_frame_and_models, data_and_runs_never_import_train,
         checkpoint_imports_only_fileio, blender_scripts_import_neither_package, metrics_never_import_train_or_models]

# A file written into the named module breaks the rule (each case: importer, is_package, source); the test
# below runs every case through the same parser and rule, so a rule that could never fire is caught.
BREAKING = {
    curation_imports_only_fullformer: ("curation.split", False, "def f():\n    import benchmarks.quality\n"),
    fullformer_never_imports_curation: ("fullformer.mesh", False, "def f():\n    from curation.split import x\n"),
    models_import_only_torch_frame_and_models: ("fullformer.models.gpt", False, "def f():\n    from ..config import C\n"),
    data_and_runs_never_import_train: ("fullformer.data.tokens", False, "def f():\n    from ..train import loop\n"),
    checkpoint_imports_only_fileio: ("fullformer.checkpoint", False, "from .config import load_config\n"),
    blender_scripts_import_neither_package: ("blender_scripts.render", False, "import fullformer.frame\n"),
    metrics_never_import_train_or_models: ("fullformer.metrics", True, "from ..models.vqudf import VQUDF\n"),
}
# ... and the same module importing what the rule allows does not.
KEEPING = {
    curation_imports_only_fullformer: ("curation.split", False, "import numpy\nfrom fullformer.fileio import x\n"),
    fullformer_never_imports_curation: ("fullformer.demo.pipeline", False, "from curation.split import x\n"),
    models_import_only_torch_frame_and_models: ("fullformer.models.gpt", False, "import math, torch\nfrom ..frame import g\nfrom .ranges import r\n"),
    data_and_runs_never_import_train: ("fullformer.runs", False, "from .checkpoint import load_checkpoint\n"),
    checkpoint_imports_only_fileio: ("fullformer.checkpoint", False, "import re, numpy, torch\nfrom .fileio import a\n"),
    blender_scripts_import_neither_package: ("blender_scripts.render", False, "import json, numpy\n"),
    metrics_never_import_train_or_models: ("fullformer.metrics.scores", False, "from .chamfer import cd\nfrom ..frame import f\n"),
}


def test_the_import_graph_sees_every_module_and_function_level_imports():
    files = project_files()
    names = {module_name(p) for p in files}
    assert {"fullformer.checkpoint", "fullformer.runs", "fullformer.data.tokens", "fullformer.models.vqudf",
            "fullformer.demo.pipeline", "curation.filter", "blender_scripts.score_interior"} <= names
    graph = import_graph()
    assert {"fullformer.checkpoint", "fullformer.runs", "fullformer.data.tokens", "curation.filter",
            "blender_scripts.score_interior"} <= {i.importer for i in graph}
    # relative forms resolve to absolute names, function-level ones are seen and marked
    found = imports_in_source("from . import cache\nfrom ..fileio import atomic_path\n"
                              "def f():\n    from .npzfile import read_npz\n    import importlib\n"
                              "    importlib.import_module('fullformer.train.loop')\n",
                              "fullformer.data.tokens")
    seen = [(i.imported, i.in_function) for i in found]
    assert ("fullformer.fileio", False) in seen and ("fullformer.data", False) not in seen
    assert ("fullformer.data.cache", False) in seen and ("fullformer.data.npzfile", True) in seen
    assert ("fullformer.train.loop", True) in seen
    assert imports_in_source("from .. import runs\n", "fullformer.data", is_package=True)[-1].imported == \
        "fullformer.runs"


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.__name__)
def test_each_rule_can_fail_and_lets_the_allowed_imports_through(rule):
    importer, is_package, source = BREAKING[rule]
    assert any(rule(i) for i in imports_in_source(source, importer, is_package)), f"{rule.__name__} never fires"
    importer, is_package, source = KEEPING[rule]
    wrong = [str(i) for i in imports_in_source(source, importer, is_package) if rule(i)]
    assert not wrong, wrong


@pytest.mark.parametrize("rule", RULES, ids=lambda r: r.__name__)
def test_arrow_rule_holds_in_the_repository(rule):
    graph = import_graph()
    broken = [str(i) for i in graph if rule(i)]
    assert not broken, f"{rule.__name__}: {(rule.__doc__ or '').strip()}\n" + "\n".join(broken)


# --- preset headers: every value says where it comes from --------------------------------------------------

TAG = re.compile(r"\[([^\]]+)\]")
LEADING_TAGS = re.compile(r"^(\s*\[[^\]]+\])+")  # a value's comment opens with its tags: "# [paper] K = 16"
# The tag vocabulary docs/presets.md defines for every preset; a preset may add its own tags in its header.
BASE_TAGS = ("paper", "NDF", "standard", "authors", "toolkit")


def _header_and_values(text: str) -> tuple[list[str], list[tuple[str, str]]]:
    """(comment lines before the first key, [(key path, comment of its line)] for every value line)."""
    lines = text.splitlines()
    first_key = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#"))
    header = [ln for ln in lines[:first_key] if ln.startswith("#")]
    values, stack = [], []
    for ln in lines[first_key:]:
        body, _, comment = ln.partition("#")
        if not body.strip():
            continue
        indent = len(body) - len(body.lstrip())
        key, _, value = body.strip().partition(":")
        stack = [(d, k) for d, k in stack if d < indent]
        if not value.strip():  # a section (model:, train:, ...)
            stack.append((indent, key))
            continue
        if key != "extends":
            values.append((".".join([k for _, k in stack] + [key]), comment.strip()))
    return header, values


def preset_tag_problems(text: str, parent_header: list[str] | None = None) -> list[str]:
    """What is wrong with one preset file: no header, a value without a source tag (or an ``unused`` note),
    or a tag that neither docs/presets.md nor the file's header (or its parent's) defines."""
    header, values = _header_and_values(text)
    if not header:
        return ["no header comment before the first key"]
    known = set(BASE_TAGS)
    for ln in header + (parent_header or []):
        known.update(t.split(",")[0].strip() for t in TAG.findall(ln))
    problems = []
    for key, comment in values:
        lead = LEADING_TAGS.match(comment)
        tags = [t.split(",")[0].strip() for t in TAG.findall(lead.group(0))] if lead else []
        if not tags and not comment.startswith("unused"):
            problems.append(f"{key}: no source tag")
        problems += [f"{key}: tag [{t}] is defined neither in docs/presets.md nor in the header"
                     for t in tags if t not in known]
    return problems


def test_docs_define_the_base_tags():
    notes = (ROOT / "docs" / "presets.md").read_text()
    for tag in BASE_TAGS:
        assert f"`[{tag}]`" in notes, tag


@pytest.mark.parametrize("kind", ["vqudf", "gpt"])
def test_every_value_of_every_preset_names_its_source(kind):
    names = list_presets(kind)
    assert {"paper", "authors", "recommended", "cpu-small"} <= set(names), names
    problems = {}
    for name in names:
        text = preset_path(kind, name).read_text()
        parent = yaml.safe_load(text).get("extends")
        parent_header = _header_and_values(preset_path(kind, parent).read_text())[0] if parent else None
        found = preset_tag_problems(text, parent_header)
        if found:
            problems[f"{kind}/{name}"] = found
    assert not problems, problems


def test_the_preset_check_can_fail():
    good = "# [small] shrunk for 2 cores\nmodel:\n  n_layer: 4   # [small]\n  n_head: 4   # [paper] 8 heads\n" \
           "  dead: 1   # unused without restarts\ntrain:\n  lr: 1.0e-3  # [toolkit]\n"
    assert preset_tag_problems(good) == []
    assert preset_tag_problems(good.replace("  # [toolkit]", "")) == ["train.lr: no source tag"]
    assert preset_tag_problems(good.replace("[toolkit]", "[made-up]")) == [
        "train.lr: tag [made-up] is defined neither in docs/presets.md nor in the header"]
    assert preset_tag_problems(good.split("\n", 1)[1]) == ["no header comment before the first key"]
    # a bracket later in the comment is not a tag: "lr: 1  # from [small]" has none
    assert preset_tag_problems(good.replace("# [toolkit]", "# from [toolkit]")) == ["train.lr: no source tag"]
    # a tag defined in the parent preset's header is known to the child
    child = "# the parent's tags apply\nextends: p\nmodel:\n  n_layer: 2   # [small]\n"
    assert preset_tag_problems(child, ["# [small] shrunk"]) == []
    assert preset_tag_problems(child.replace("[small]", "[tiny]"), ["# [small] shrunk"]) != []


# --- the repository cites only what it contains -------------------------------------------------------------

TEXT_SUFFIXES = {".py", ".md", ".yaml", ".yml", ".toml", ".sh", ".cfg", ".txt"}
OUTSIDE_FILE = "REFERENCE" + ".md"  # split so this file does not match itself
ISSUE_NUMBER = re.compile(r"\bissues?\s*#?\d+|\bissue\s+\w+\s+item|#\d{1,3}\b(?=\))", re.IGNORECASE)


def repository_text_files() -> list[Path]:
    """The files a reader of the repository gets (git's tracked and untracked-not-ignored files)."""
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, text=True, check=True).stdout.split()
    return [ROOT / p for p in listed if (ROOT / p).is_file()
            and (Path(p).suffix in TEXT_SUFFIXES or Path(p).name == "Makefile")]


def test_no_file_cites_what_the_repository_does_not_hold():
    """No file names the outside reference notes (the facts live in docs/reference.md) or an issue number a
    reader cannot look up."""
    files = repository_text_files()
    assert any(f.name == "README.md" for f in files) and any(f.suffix == ".yaml" for f in files)
    cites, issues = [], []
    for path in files:
        if path.resolve() == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            where = f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}"
            if OUTSIDE_FILE in line:
                cites.append(where)
            if ISSUE_NUMBER.search(line):
                issues.append(where)
    assert not cites, "cite docs/reference.md (by section name) instead:\n" + "\n".join(cites)
    assert not issues, "say what the thing is instead of an issue number:\n" + "\n".join(issues)
    assert ISSUE_NUMBER.search("the far field (issue 19)") and ISSUE_NUMBER.search("Targets (issue #4)")
    assert ISSUE_NUMBER.search("Issue 16 item 2: query") and not ISSUE_NUMBER.search("an issue with 3 cars")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def broken_links(path: Path) -> list[str]:
    """Relative links of one markdown file whose target file (or heading anchor) does not exist."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # code blocks hold no links
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+://|mailto:", target):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path.resolve()
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md":
            anchors = {_anchor(h) for h in re.findall(r"^#+\s+(.*)$", dest.read_text(), flags=re.M)}
            if anchor not in anchors:
                bad.append(f"{target}: no heading '{anchor}' in {dest.name}")
    return bad


def test_every_link_of_the_readme_and_docs_resolves():
    pages = [ROOT / "README.md", ROOT / "data_manifests" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    bad = {str(p.relative_to(ROOT)): b for p in pages if (b := broken_links(p))}
    assert not bad, bad


def test_the_link_check_can_fail(tmp_path):
    (tmp_path / "a.md").write_text("# Far field\n[ok](b.md#gpu) [self](#far-field) [gone](c.md) [bad](b.md#cpu)\n"
                                   "```\n[in code](nowhere.md)\n```\n[web](https://example.org)\n")
    (tmp_path / "b.md").write_text("## GPU\n")
    assert broken_links(tmp_path / "a.md") == ["c.md: no such file", "b.md#cpu: no heading 'cpu' in b.md"]


def test_the_readme_opens_with_the_two_commands_and_stays_short():
    """A newcomer reads it in five minutes: `make demo` and `make test` first (CI runs `make test` through
    .ci/run), at most 200 lines, the measured tables in docs/ (a README table is no measurement)."""
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert lines[0] == "```bash" and lines[1].startswith("make demo ") and lines[2].startswith("make test ")
    assert "make test" in (ROOT / ".ci" / "run").read_text()
    assert len(lines) <= 200, len(lines)
    assert not [ln for ln in lines if ln.startswith("|")], "measured tables live in docs/, one place each"
