"""The test suite's own rules, checked over every file under tests/ (issue 12).

1. A ``time.sleep(`` (or ``asyncio.sleep(``) in a test file carries ``# not a wait: <why>`` on
   the same line: pacing a publisher, a measurement window, a child process's own body. A sleep
   that waits for something to happen is replaced by waiting on that thing (tests/support/wait.py).
   The one poll loop of the suite, tests/support/wait.py, is exempt.
2. No ``importorskip`` of, and no skip on, a package declared in pyproject.toml (dependencies
   and every optional extra): a declared dependency missing is a broken set-up, a failure.
3. No ``bind(("...", 0))`` port picker (a function that binds port 0 and hands the number out:
   the kernel gives it to the next ``bind(0)`` of any process) outside tests/support/ports.py.
   A socket bound to port 0 and used itself is fine.

Each checker is first shown to catch a planted violation, so that none of these tests can pass
by checking nothing.
"""

from __future__ import annotations

import ast
import importlib.metadata
import io
import re
import tokenize
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
WAIT_HELPER = TESTS / "support" / "wait.py"
PORT_ALLOCATOR = TESTS / "support" / "ports.py"

SLEEP = re.compile(r"\b(?:time|asyncio)\.sleep\(|(?<![\w.])sleep\(")
REASON = re.compile(r"#\s*not a wait:\s*\S")
# Import (or script) names that differ from the distribution's, for distributions that may not be
# installed where this runs; installed ones add theirs from their metadata.
ALIASES = {
    "eclipse-zenoh": {"zenoh"},
    "mavproxy": {"MAVProxy", "mavproxy", "mavproxy.py"},
    "pyyaml": {"yaml"},
    "pyserial": {"serial"},
    "dockerfile-parse": {"dockerfile_parse"},
    "pytest-xdist": {"xdist"},
    "pytest-timeout": {"pytest_timeout"},
}


def suite_files() -> list[Path]:
    """Every Python file under tests/ but this one (its planted violations are strings)."""
    here = Path(__file__).resolve()
    return sorted(p for p in TESTS.rglob("*.py") if "__pycache__" not in p.parts and p.resolve() != here)


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


# ----------------------------------------------------------------------------- declared packages
def _norm(dist: str) -> str:
    return re.sub(r"[-_.]+", "-", dist).lower()


def declared_distributions(pyproject: Path = ROOT / "pyproject.toml") -> set[str]:
    project = tomllib.loads(pyproject.read_text())["project"]
    reqs = list(project.get("dependencies", []))
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return {_norm(re.match(r"[A-Za-z0-9._-]+", r).group(0)) for r in reqs}


def declared_import_names(dists: set[str]) -> dict[str, str]:
    """import or script name -> distribution, for every declared distribution."""
    names: dict[str, str] = {}
    installed: dict[str, set[str]] = {}
    for top, owners in importlib.metadata.packages_distributions().items():
        for owner in owners:
            installed.setdefault(_norm(owner), set()).add(top)
    for dist in dists:
        for name in {dist, dist.replace("-", "_"), *ALIASES.get(dist, ()), *installed.get(dist, ())}:
            if len(name) >= 3 and not name.startswith("_"):  # not "py" or "_pytest": too generic to match text
                names[name] = dist
    return names


# ----------------------------------------------------------------------------- checkers
def sleep_violations(path: Path, text: str) -> list[str]:
    """Lines with a sleep call (code or child-process code in a string) but no ``# not a wait:`` reason."""
    if path == WAIT_HELPER:
        return []
    comments: dict[int, int] = {}  # line -> column where its comment starts
    try:
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT:
                comments[tok.start[0]] = tok.start[1]
    except (tokenize.TokenError, SyntaxError):
        pass
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        for m in SLEEP.finditer(line):
            if n in comments and m.start() >= comments[n]:
                continue  # in a comment
            if re.match(r"\s*(async\s+)?def\s+sleep\(", line):
                continue
            if not REASON.search(line, m.end()):
                out.append(f"{_rel(path)}:{n}: {line.strip()}")
            break
    return out


def _call_name(node: ast.Call) -> str:
    f = node.func
    parts = []
    while isinstance(f, ast.Attribute):
        parts.append(f.attr)
        f = f.value
    if isinstance(f, ast.Name):
        parts.append(f.id)
    return ".".join(reversed(parts))


def _mentions(text: str, names: dict[str, str]) -> list[str]:
    return sorted({dist for name, dist in names.items()
                   if re.search(rf"(?<![\w]){re.escape(name)}(?![\w])", text, flags=re.IGNORECASE)})


def skip_violations(path: Path, text: str, names: dict[str, str]) -> list[str]:
    """importorskip of a declared package; a skip whose reason, condition or ImportError handler names one."""
    tree = ast.parse(text, filename=str(path))
    parents: dict[ast.AST, ast.AST] = {}
    for node in ast.walk(tree):
        for child in ast.iter_child_nodes(node):
            parents[child] = node
    out = []

    def context(node: ast.AST) -> str:
        """The conditions and except handlers a skip call sits in (the reason it runs)."""
        parts = []
        while node in parents:
            parent = parents[node]
            if isinstance(parent, ast.If) and node in parent.body:
                parts.append(ast.get_source_segment(text, parent.test) or "")
            if isinstance(parent, ast.ExceptHandler) and parent.type is not None:
                caught = ast.get_source_segment(text, parent.type) or ""
                if "ImportError" in caught or "ModuleNotFoundError" in caught:
                    tried = parents.get(parent)
                    if isinstance(tried, ast.Try):
                        parts += [ast.get_source_segment(text, s) or "" for s in tried.body]
            node = parent
        return "\n".join(parts)

    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = _call_name(node)
        where = f"{_rel(path)}:{node.lineno}"
        if name.endswith("importorskip"):
            arg = node.args[0] if node.args else None
            module = arg.value if isinstance(arg, ast.Constant) and isinstance(arg.value, str) else None
            if module is None:
                out.append(f"{where}: importorskip of a computed name")
            elif dists := _mentions(module.split(".")[0], names):
                out.append(f"{where}: importorskip({module!r}) of declared {', '.join(dists)}")
        elif name in ("pytest.skip", "skip", "pytest.mark.skip", "pytest.mark.skipif"):
            said = " ".join(ast.get_source_segment(text, a) or "" for a in [*node.args, *(k.value for k in node.keywords)])
            if dists := _mentions(said + "\n" + context(node), names):
                out.append(f"{where}: skips on declared {', '.join(dists)}")
    return sorted(out, key=lambda v: int(v.split(":")[1]))


def picker_violations(path: Path, text: str) -> list[str]:
    """Functions that bind port 0, read the number and return it (the socket itself is not kept)."""
    if path == PORT_ALLOCATOR:
        return []
    tree = ast.parse(text, filename=str(path))
    out = []
    for fn in ast.walk(tree):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        binds0 = [n for n in ast.walk(fn) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                  and n.func.attr == "bind" and n.args and isinstance(n.args[0], ast.Tuple)
                  and len(n.args[0].elts) == 2 and isinstance(n.args[0].elts[1], ast.Constant)
                  and n.args[0].elts[1].value == 0]
        if not binds0:
            continue
        from_sockname = {t.id for n in ast.walk(fn) if isinstance(n, ast.Assign) and "getsockname" in ast.dump(n.value)
                         for t in n.targets if isinstance(t, ast.Name)}
        for ret in (n for n in ast.walk(fn) if isinstance(n, ast.Return) and n.value is not None):
            dumped = ast.dump(ret.value)
            if "getsockname" in dumped or any(isinstance(x, ast.Name) and x.id in from_sockname for x in ast.walk(ret.value)):
                out.append(f"{_rel(path)}:{binds0[0].lineno}: {fn.name}() hands out a bind(0) port")
                break
    return out


# ----------------------------------------------------------------------------- the checkers can fail
PLANTED_SLEEPS = '''
import asyncio, time
time.sleep(0.3)  # let the subscription propagate
time.sleep(0.01)  # not a wait: paces the publisher at 100 Hz
await asyncio.sleep(1)
code = "import time; time.sleep(60)"
code = "import time; time.sleep(60)"  # not a wait: the child's own body
# time.sleep(1) in a comment is no call
'''

PLANTED_SKIPS = '''
import pytest
mavsdk = pytest.importorskip("mavsdk")
docker = pytest.importorskip("docker")
if not MAVPROXY.exists():
    pytest.skip("not installed")
try:
    import zenoh
except ImportError:
    pytest.skip("no transport")
if shutil.which("tc") is None:
    pytest.skip("tc (iproute2) not found")
@pytest.mark.skipif(jsbsim is None, reason="flight dynamics")
def test_x(): ...
'''

PLANTED_PICKERS = '''
import socket
def free_tcp_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
def free_port(kind):
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port
def tap():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s
'''


def test_the_checkers_flag_planted_violations_and_only_those():
    fake = TESTS / "planted.py"
    sleeps = sleep_violations(fake, PLANTED_SLEEPS)
    assert [v.split(":")[1] for v in sleeps] == ["3", "5", "6"], sleeps
    names = declared_import_names(declared_distributions())
    skips = skip_violations(fake, PLANTED_SKIPS, names)
    assert [v.split(":")[1] for v in skips] == ["3", "6", "10", "13"], skips
    pickers = picker_violations(fake, PLANTED_PICKERS)
    assert [v.split(": ")[1] for v in pickers] == ["free_tcp_port() hands out a bind(0) port",
                                                  "free_port() hands out a bind(0) port"], pickers


def test_declared_names_include_those_that_differ_from_the_distribution():
    names = declared_import_names(declared_distributions())
    for name, dist in [("zenoh", "eclipse-zenoh"), ("mavsdk", "mavsdk"), ("MAVProxy", "mavproxy"),
                       ("mavproxy.py", "mavproxy"), ("yaml", "pyyaml"), ("jsbsim", "jsbsim")]:
        assert names.get(name) == dist, (name, names.get(name))


# ----------------------------------------------------------------------------- the rules, over tests/
def test_no_sleep_in_a_test_without_a_reason():
    found = [v for p in suite_files() for v in sleep_violations(p, p.read_text())]
    assert found == [], "a sleep that waits for something: wait on it (tests/support/wait.py), or say why " \
                        "it is no wait with '# not a wait: <why>':\n" + "\n".join(found)


def test_no_skip_on_a_declared_dependency():
    names = declared_import_names(declared_distributions())
    found = [v for p in suite_files() for v in skip_violations(p, p.read_text(), names)]
    assert found == [], "a declared dependency missing is a failure, not a skip:\n" + "\n".join(found)


def test_one_port_allocator():
    found = [v for p in suite_files() for v in picker_violations(p, p.read_text())]
    assert found == [], "use tests/support/ports.py (free_port, free_instance, zenoh_endpoint):\n" + "\n".join(found)
