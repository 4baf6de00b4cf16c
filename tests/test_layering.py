"""The package's layers import only downwards (docs/design-notes.md "Package map").

workspace < env, networks < algorithms < training < experiments: the simulator and the
networks know nothing of the learner, the algorithms nothing of the training scripts.
"""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = {  # package -> the hclm_jax packages it must not import
    "hclm_jax/workspace.py": ("env", "networks", "algorithms", "training"),
    "hclm_jax/config_checks.py": ("env", "networks", "algorithms", "training"),
    "hclm_jax/overrides.py": ("env", "networks", "algorithms", "training"),
    "hclm_jax/env": ("networks", "algorithms", "training"),
    "hclm_jax/networks": ("env", "algorithms", "training"),
    "hclm_jax/algorithms": ("training",),
}


def _imports(path: pathlib.Path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "hclm_jax":
                for alias in node.names:
                    yield node.lineno, f"hclm_jax.{alias.name}"
            else:
                yield node.lineno, node.module


def _files(layer: str):
    p = ROOT / layer
    return [p] if p.suffix == ".py" else sorted(p.rglob("*.py"))


@pytest.mark.parametrize("layer", sorted(LAYERS))
def test_no_upward_import(layer):
    bad = []
    for path in _files(layer):
        for line, name in _imports(path):
            parts = name.split(".")
            if parts[0] == "hclm_jax" and len(parts) > 1 and parts[1] in LAYERS[layer]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_the_check_sees_an_upward_import(tmp_path):
    """The scan itself: a file importing the learner from the env layer is reported."""
    f = tmp_path / "bad.py"
    f.write_text("from hclm_jax.algorithms.q_targets import seq_target\nimport hclm_jax.training.rollout\n")
    names = [n for _, n in _imports(f)]
    assert names == ["hclm_jax.algorithms.q_targets", "hclm_jax.training.rollout"]
