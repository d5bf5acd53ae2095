"""Size and documentation figures of the packages: the largest modules and functions, and the
public functions without a docstring (issue 27's before-and-after figures).

    python tools/code_figures.py desim agents planning web_viewer

A function is public when its name and every enclosing class's name have no leading
underscore (functions nested in functions are not counted); lines are physical lines.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def _functions(tree: ast.AST) -> list[tuple[str, ast.AST, bool]]:
    out: list[tuple[str, ast.AST, bool]] = []

    def visit(node: ast.AST, prefix: str, public: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                out.append((prefix + child.name, child, public and not child.name.startswith("_")))
                visit(child, prefix + child.name + ".", False)
            elif isinstance(child, ast.ClassDef):
                visit(child, prefix + child.name + ".", public and not child.name.startswith("_"))

    visit(tree, "", True)
    return out


def main(packages: list[str]) -> int:
    modules: list[tuple[int, str]] = []
    functions: list[tuple[int, str]] = []
    undocumented: dict[str, tuple[int, int]] = {}
    for package in packages:
        total = missing = 0
        for path in sorted(Path(package).rglob("*.py")):
            source = path.read_text(encoding="utf-8")
            modules.append((source.count("\n"), str(path)))
            for name, node, public in _functions(ast.parse(source)):
                assert isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                functions.append((length, f"{path}:{node.lineno} {name}"))
                if public:
                    total += 1
                    missing += ast.get_docstring(node) is None
        undocumented[package] = (missing, total)
    print("largest modules (lines):")
    for n, where in sorted(modules, reverse=True)[:12]:
        print(f"  {n:5d} {where}")
    print("modules over 500 lines:", sum(1 for n, _ in modules if n > 500))
    print("largest functions (lines):")
    for n, where in sorted(functions, reverse=True)[:15]:
        print(f"  {n:5d} {where}")
    print("functions over 80 lines:", sum(1 for n, _ in functions if n > 80))
    print("functions over 50 lines:", sum(1 for n, _ in functions if n > 50))
    for package, (missing, total) in undocumented.items():
        print(f"public functions without a docstring in {package}: {missing} of {total}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or ["planning", "desim", "agents", "web_viewer"]))
