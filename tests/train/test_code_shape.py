"""The training code stays in parts a newcomer can read: no function in
``datafactory/train/`` is longer than :data:`MAX_FUNCTION_LINES` lines."""

from __future__ import annotations

import ast
from pathlib import Path

TRAIN = Path(__file__).resolve().parents[2] / "datafactory" / "train"
MAX_FUNCTION_LINES = 80


def function_lengths(path: Path) -> dict[str, int]:
    """``qualified name -> lines`` of every function and method in ``path``, from its
    ``def`` (decorators included) to its last line, docstring included."""
    out: dict[str, int] = {}

    def visit(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                first = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                assert child.end_lineno is not None
                out[f"{prefix}{child.name}"] = child.end_lineno - first + 1
                visit(child, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}{child.name}.")

    visit(ast.parse(path.read_text()), "")
    return out


def test_the_measure_counts_a_function_from_its_decorator_to_its_last_line(tmp_path):
    f = tmp_path / "m.py"
    f.write_text(
        "class A:\n    @property\n    def b(self):\n        '''doc'''\n        return 1\n\n"
        "def c():\n    def d():\n        pass\n    return d\n"
    )
    assert function_lengths(f) == {"A.b": 4, "c": 4, "c.d": 2}


def test_no_function_in_train_is_longer_than_80_lines():
    long = {
        f"{path.name}:{name}": n
        for path in sorted(TRAIN.glob("*.py"))
        for name, n in function_lengths(path).items()
        if n > MAX_FUNCTION_LINES
    }
    assert not long, f"split these into parts of at most {MAX_FUNCTION_LINES} lines: {long}"
