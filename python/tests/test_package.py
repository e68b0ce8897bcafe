"""The package as installed: its stubs describe the native module, and it runs on the
importing interpreter's packages (no venv of its own)."""

import ast
import pathlib
import subprocess
import sys
import textwrap

import pytest

import recede
import recede._recede as native

STUB = pathlib.Path(recede.__file__).with_name("_recede.pyi")


def stub_names() -> dict[str, ast.AST]:
    tree = ast.parse(STUB.read_text())
    names = {}
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            names[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names[node.target.id] = node
    return names


def test_the_stubs_name_every_public_object_of_the_native_module():
    public = {n for n in dir(native) if not n.startswith("_")} | {"__version__"}
    declared = set(stub_names())
    assert public - declared == set(), "in the module, not in _recede.pyi"
    # Aliases the stub defines for its own annotations are not module objects.
    assert declared - public <= {"ArrayLike", "Array", "Stats", "Estimate"}, "in _recede.pyi only"
    # recede.sweep is Python (recede/sweep.py) over private functions of the module.
    assert set(recede.__all__) - {"sweep"} <= public


def test_the_stubs_name_every_public_member_of_the_classes():
    names = stub_names()
    for cls in (recede.Robot, recede.Reference, recede.Tracker):
        node = names[cls.__name__]
        declared = {
            n.name if isinstance(n, ast.FunctionDef) else n.target.id
            for n in node.body
            if isinstance(n, (ast.FunctionDef, ast.AnnAssign))
        }
        public = {n for n in dir(cls) if not n.startswith("_")}
        assert public - declared == set(), f"{cls.__name__}: members missing from the stub"
        assert declared - public - {"__init__"} == set(), f"{cls.__name__}: stub only"


def test_everything_public_has_a_docstring():
    for name in recede.__all__:
        obj = getattr(recede, name)
        if callable(obj):
            assert obj.__doc__ and len(obj.__doc__) > 20, name
    for cls in (recede.Robot, recede.Reference, recede.Tracker):
        for member in dir(cls):
            if not member.startswith("_"):
                assert getattr(cls, member).__doc__, f"{cls.__name__}.{member}"


def test_the_package_is_typed():
    assert STUB.with_name("py.typed").exists()


def test_errors_are_value_errors():
    assert issubclass(recede.Error, ValueError)


def run_isolated(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_pinocchio_comes_from_the_importing_interpreter():
    done = run_isolated(
        """
        import sys, recede
        recede.Robot("panda")
        import pinocchio
        print(pinocchio.__file__)
        print(sys.prefix)
        """
    )
    assert done.returncode == 0, done.stderr
    pin_file, prefix = done.stdout.split()
    assert pin_file.startswith(prefix), "pinocchio was not loaded from this interpreter"


def test_a_missing_pinocchio_names_the_pip_install_for_this_interpreter():
    # A finder that makes `import pinocchio` fail as in an environment without `pin`.
    done = run_isolated(
        """
        import importlib.abc, importlib.machinery, sys
        class Missing(importlib.abc.MetaPathFinder, importlib.abc.Loader):
            def find_spec(self, name, path, target=None):
                if name == "pinocchio":
                    return importlib.machinery.ModuleSpec(name, self)
            def create_module(self, spec):
                raise ModuleNotFoundError("No module named 'pinocchio'")
            def exec_module(self, module):
                pass
        sys.meta_path.insert(0, Missing())
        import recede
        try:
            recede.Robot("panda")
        except recede.Error as e:
            print(e)
        else:
            print("no error")
        """
    )
    assert done.returncode == 0, done.stderr
    message = done.stdout.strip()
    assert "`pin`" in message, message
    assert f"{sys.executable} -m pip install pin==" in message, message


def test_what_would_not_fit_in_memory_is_refused_before_it_is_allocated(panda):
    # 2e7 stages of Panda hold about 100 GiB of A, B, d: more than any machine here has.
    long = recede.Reference.sine(panda, duration=1e5)
    with pytest.raises(recede.Error, match="GiB .* shorten the reference or raise ts"):
        recede.linearize_trajectory(panda, long)
    # The nodes alone (a few GiB) are beyond the most a nominal may have.
    for call in (
        lambda: recede.Tracker(panda, long, constraints="none"),
        lambda: long.sample(panda),
    ):
        with pytest.raises(recede.Error, match="more than 16777216"):
            call()


def test_the_memory_budget_comes_from_the_environment():
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "import recede; p = recede.Robot('planar_2link');"
            "recede.Tracker(p, recede.Reference.sine(p, duration=600.0), constraints='none')",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={**__import__("os").environ, "RECEDE_MAX_MEMORY_GIB": "0.001"},
    )
    assert done.returncode != 0
    assert "recede.Error: 120021 reference nodes of 2 joints needs about" in done.stderr, done.stderr
