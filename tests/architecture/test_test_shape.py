"""The shape of the tests: every test states an expectation.

A test passes when nothing raises, so a test without an expectation passes whatever the code does. The
check parses every tests/**/test_*.py with `ast` and lists each test (module-level `test_*` functions
and `test_*` methods of `Test*` classes) whose body holds no expectation and calls no function that
holds one. Expectations: an `assert` statement; `pytest.raises` / `pytest.fail` / `pytest.warns` /
`pytest.approx`; a call of a function named `assert*` (numpy.testing's `assert_allclose`, a mock's
`assert_called_once`). Calls are followed transitively into functions of the same module, methods of
the same class (`self.f()`), and functions imported from a module under tests/ (`from tests.server.live
import f`, `import synthetic_scene as ss; ss.f()`). Fixtures are not followed: an assert inside a
fixture is set-up that failed, not what the test claims.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
TESTS = REPO_ROOT / "tests"
PYTEST_EXPECTATIONS = frozenset({"raises", "fail", "warns", "approx"})

Function = ast.FunctionDef | ast.AsyncFunctionDef
Seen = frozenset[tuple[Path, str]]
"""(file, qualified name) of the functions already on the call path: recursion is no expectation."""


@dataclass
class Module:
    """What the check needs of one parsed module."""

    path: Path
    functions: dict[str, Function] = field(default_factory=dict)
    classes: dict[str, dict[str, Function]] = field(default_factory=dict)
    imported_functions: dict[str, tuple[Path, str]] = field(default_factory=dict)
    """Local name → (file of a tests/ module, function name in it)."""
    imported_modules: dict[str, Path] = field(default_factory=dict)
    """Local name → file of a tests/ module imported whole."""
    pytest_modules: set[str] = field(default_factory=set)
    """Local names of the pytest module (`import pytest`)."""
    pytest_functions: set[str] = field(default_factory=set)
    """Local names bound to pytest's expectation functions (`from pytest import raises`)."""


def _resolve(name: str, importer: Path, tests_root: Path) -> Path | None:
    """The file under `tests_root` that `import name` means from `importer`, or None when it is not a
    tests module: dotted from the repository root (`tests.server.live`), or a bare name found beside the
    importer or in a folder above it up to `tests_root` (the test folders put themselves on sys.path)."""
    parts = name.split(".")
    candidates = [tests_root.parent.joinpath(*parts)]
    folder = importer.parent
    while True:
        candidates.append(folder.joinpath(*parts))
        if folder == tests_root or tests_root not in folder.parents:
            break
        folder = folder.parent
    for base in candidates:
        for path in (base.with_suffix(".py"), base / "__init__.py"):
            if path.is_file() and tests_root in path.parents:
                return path
    return None


def parse_module(path: Path, tests_root: Path = TESTS) -> Module:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    mod = Module(path)
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            mod.functions[node.name] = node
        elif isinstance(node, ast.ClassDef):
            mod.classes[node.name] = {
                n.name: n for n in node.body if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            }
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "pytest":
                    mod.pytest_modules.add(alias.asname or "pytest")
                elif (target := _resolve(alias.name, path, tests_root)) is not None:
                    mod.imported_modules[alias.asname or alias.name] = target
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "pytest":
                expecting = (a for a in node.names if a.name in PYTEST_EXPECTATIONS)
                mod.pytest_functions |= {a.asname or a.name for a in expecting}
                continue
            target = _resolve(node.module, path, tests_root)
            for alias in node.names:
                submodule = _resolve(f"{node.module}.{alias.name}", path, tests_root)
                if submodule is not None:
                    mod.imported_modules[alias.asname or alias.name] = submodule
                elif target is not None:
                    mod.imported_functions[alias.asname or alias.name] = (target, alias.name)
    return mod


class ExpectationFinder:
    """Whether a function holds an expectation, directly or through the functions it calls."""

    def __init__(self, tests_root: Path = TESTS) -> None:
        self.tests_root = tests_root
        self._modules: dict[Path, Module] = {}

    def module(self, path: Path) -> Module:
        if path not in self._modules:
            self._modules[path] = parse_module(path, self.tests_root)
        return self._modules[path]

    def has_expectation(
        self, mod: Module, fn: Function, cls: str | None = None, seen: Seen = frozenset()
    ) -> bool:
        key = (mod.path, f"{cls}.{fn.name}" if cls else fn.name)
        if key in seen:
            return False
        seen = seen | {key}
        for node in (n for stmt in fn.body for n in ast.walk(stmt)):
            if isinstance(node, ast.Assert):
                return True
            if isinstance(node, ast.Call) and self._call_expects(mod, node.func, cls, seen):
                return True
        return False

    def _call_expects(self, mod: Module, f: ast.expr, cls: str | None, seen: Seen) -> bool:
        # A function the check can read is judged by its body, whatever its name; others (numpy's,
        # a mock's) by their name.
        if isinstance(f, ast.Name):
            if f.id in mod.functions:
                return self.has_expectation(mod, mod.functions[f.id], None, seen)
            if f.id in mod.imported_functions:
                path, name = mod.imported_functions[f.id]
                other = self.module(path)
                fn = other.functions.get(name)
                return fn is not None and self.has_expectation(other, fn, None, seen)
            return f.id in mod.pytest_functions or f.id.startswith("assert")
        if not isinstance(f, ast.Attribute):
            return False
        if isinstance(f.value, ast.Name):
            owner = f.value.id
            if owner in mod.pytest_modules:
                return f.attr in PYTEST_EXPECTATIONS
            if owner == "self" and cls is not None and f.attr in mod.classes.get(cls, {}):
                return self.has_expectation(mod, mod.classes[cls][f.attr], cls, seen)
            if owner in mod.imported_modules:
                other = self.module(mod.imported_modules[owner])
                fn = other.functions.get(f.attr)
                return fn is not None and self.has_expectation(other, fn, None, seen)
        return f.attr.startswith("assert")


def list_tests_without_expectation(
    paths: list[Path], root: Path = REPO_ROOT, tests_root: Path = TESTS
) -> list[str]:
    """`file:line name` of every test in `paths` that neither holds nor calls an expectation."""
    finder = ExpectationFinder(tests_root)
    found = []
    for path in paths:
        mod = finder.module(path)
        tests: list[tuple[str | None, Function]] = [
            (None, fn) for name, fn in mod.functions.items() if name.startswith("test")
        ]
        tests += [
            (cls, fn)
            for cls, methods in mod.classes.items()
            if cls.startswith("Test")
            for name, fn in methods.items()
            if name.startswith("test")
        ]
        for cls, fn in tests:
            if not finder.has_expectation(mod, fn, cls):
                found.append(f"{path.relative_to(root)}:{fn.lineno} {cls + '.' if cls else ''}{fn.name}")
    return found


def test_every_test_states_an_expectation() -> None:
    found = list_tests_without_expectation(sorted(TESTS.rglob("test_*.py")))
    assert found == [], f"tests without an assert or a pytest expectation: {found}"


def test_the_check_reports_a_test_without_an_expectation(tmp_path: Path) -> None:
    tests = tmp_path / "tests"
    (tests / "sub").mkdir(parents=True)
    (tests / "helpers.py").write_text("def check(x):\n    assert x\n\n\ndef quiet(x):\n    return x\n")
    (tests / "sub" / "test_m.py").write_text(
        "import pytest\n"
        "import numpy as np\n"
        "import helpers as h\n"
        "from tests.helpers import check, quiet\n"
        "\n\n"
        "def _local(x):\n    _deeper(x)\n\n\n"
        "def _deeper(x):\n    assert x == 1\n\n\n"
        "def _loop():\n    _loop()\n\n\n"
        "def test_nothing():\n    x = 1 + 1\n    print(x)\n\n\n"
        "def test_assert():\n    assert 1 + 1 == 2\n\n\n"
        "def test_raises():\n    with pytest.raises(ValueError):\n        int('x')\n\n\n"
        "def test_numpy():\n    np.testing.assert_allclose(1.0, 1.0)\n\n\n"
        "def test_through_local_helpers():\n    _local(1)\n\n\n"
        "def test_through_an_imported_helper():\n    check(1)\n\n\n"
        "def test_through_a_module_alias():\n    h.check(1)\n\n\n"
        "def test_an_imported_helper_without_one():\n    quiet(1)\n\n\n"
        "def test_recursion_is_no_expectation():\n    _loop()\n\n\n"
        "class TestThing:\n"
        "    def _ok(self):\n        assert self.value == 3\n\n"
        "    def test_method_through_self(self):\n        self._ok()\n\n"
        "    def test_method_without(self):\n        self.value = 3\n"
    )
    found = list_tests_without_expectation(sorted(tests.rglob("test_*.py")), tmp_path, tests)
    names = [hit.split(" ", 1)[1] for hit in found]
    assert names == [
        "test_nothing",
        "test_an_imported_helper_without_one",
        "test_recursion_is_no_expectation",
        "TestThing.test_method_without",
    ]
    assert found[0] == "tests/sub/test_m.py:19 test_nothing"
