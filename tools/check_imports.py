"""The layer contract of moth_ocp and nets, checked on the source (AST; every import counts,
module-level or inside a function).  Run ``python tools/check_imports.py [ROOT]`` (``make lint``
does); exit status 1 and one line per violation when the contract is broken.

Layers (a subpackage may import from itself and from the layers listed for it)::

    _util, _version  <-  model  <-  integrate  <-  ocp  <-  control
                                    integrate  <-  data
    nets (stands alone: imports nothing from moth_ocp)
    inference, study              above data and nets
    policy                        above control, data, inference and nets
    distributed, service, cli     on top;  moth_ocp/__init__.py and moth_ocp/mpc.py re-export

Further rules:
* no import cycle between modules (function-local imports included);
* across layers, import the owning subpackage (``from ..data import X``), never one of its private
  ``_x.py`` modules; moth_ocp uses nets through ``nets`` (and ``nets.torch_backend``) only;
* no module inside a subpackage imports the top-level ``moth_ocp`` package (the re-exports);
* tests import no ``_private`` module path of moth_ocp or nets.
"""

from __future__ import annotations

import ast
import os
import sys

PKGS = ("moth_ocp", "nets")
BASE = {"_util", "_version"}
ALLOWED: dict[str, set[str]] = {
    "_version": set(),
    "_util": set(),
    "model": BASE,
    "integrate": BASE | {"model"},
    "ocp": BASE | {"model", "integrate"},
    "control": BASE | {"model", "integrate", "ocp"},
    "data": BASE | {"model", "integrate"},
    "inference": BASE | {"model", "integrate", "data", "nets"},
    "study": BASE | {"model", "integrate", "ocp", "control", "data", "inference", "nets"},
    "distributed": BASE | {"model", "integrate", "data", "nets"},
    "policy": BASE | {"model", "integrate", "ocp", "control", "data", "inference", "nets"},
    "service": BASE | {"model", "integrate", "ocp", "control", "data", "inference", "nets"},
    "cli": BASE | {"model", "integrate", "ocp", "control", "data", "inference", "study", "distributed",
                   "service", "nets", "policy"},
    "facade": BASE | {"model", "integrate", "ocp", "control", "data", "inference", "study", "distributed",
                      "service"},
    "nets": set(),
}
NETS_PUBLIC = {"nets", "nets.torch_backend"}


def _modules(root: str) -> dict[str, str]:
    mods = {}
    for pkg in PKGS:
        for d, _, files in os.walk(os.path.join(root, pkg)):
            for f in files:
                if f.endswith(".py"):
                    p = os.path.join(d, f)
                    rel = os.path.relpath(p, root)[:-3].split(os.sep)
                    if rel[-1] == "__init__":
                        rel = rel[:-1]
                    mods[".".join(rel)] = p
    return mods


def layer(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "nets":
        return "nets"
    if len(parts) == 1 or parts[1] in ("mpc", "__main__"):
        return "facade"
    return parts[1]


def _imports(mod: str, path: str, mods: dict[str, str]):
    """(target module, lineno, function-local?, named-as) for every project import in a file."""
    tree = ast.parse(open(path).read(), path)
    is_pkg = path.endswith("__init__.py")
    local_nodes = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for n in ast.walk(fn):
                if isinstance(n, (ast.Import, ast.ImportFrom)):
                    local_nodes.add(id(n))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.module == "__future__":
                continue
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                m = ".".join(base + ([node.module] if node.module else []))
            else:
                m = node.module or ""
            names = [m] + [f"{m}.{a.name}" for a in node.names]
            names = [n for n in names[1:] if n in mods] or [m]  # a submodule imported by name
        else:
            continue
        for n in names:
            t = n
            while t and t not in mods:
                t = t.rpartition(".")[0]
            if t:
                out.append((t, node.lineno, id(node) in local_nodes, n))
    return out


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]
    sys.setrecursionlimit(10000)

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in edges:
        if v not in index:
            strong(v)
    return sccs


def check(root: str) -> tuple[list[str], dict]:
    """(violations, stats) of the checkout at ``root``."""
    root = os.path.abspath(root)
    mods = _modules(root)
    problems: list[str] = []
    edges: dict[str, set[str]] = {m: set() for m in mods}
    n_local = n_total = 0
    for m, p in sorted(mods.items()):
        src = layer(m)
        for t, line, local, named in _imports(m, p, mods):
            if t == m or m.startswith(t + "."):
                if t == "moth_ocp" and layer(m) != "facade":
                    problems.append(f"{m}:{line}: imports the top-level moth_ocp package ({named}); "
                                    "import from the owning subpackage")
                continue
            edges[m].add(t)
            n_total += 1
            n_local += local
            dst = layer(t)
            where = f"{m}:{line}{' (function-local)' if local else ''}"
            if t == "moth_ocp" and src != "facade":
                problems.append(f"{where}: imports the top-level moth_ocp package; import the subpackage")
                continue
            if dst == src:
                continue
            if dst not in ALLOWED.get(src, set()):
                problems.append(f"{where}: layer {src!r} must not import layer {dst!r} ({t})")
            elif dst == "nets" and t not in NETS_PUBLIC:
                problems.append(f"{where}: imports the private nets module {t}; use the nets package")
            elif dst != "nets":
                inner = t.split(".")[2:]
                if any(part.startswith("_") for part in inner):
                    problems.append(f"{where}: imports the private module {t} of layer {dst!r}; "
                                    "import the subpackage")
    for c in _cycles(edges):
        problems.append("import cycle: " + " <-> ".join(c))
    tdir = os.path.join(root, "tests")
    for d, _, files in os.walk(tdir):
        for f in sorted(files):
            if not f.endswith(".py"):
                continue
            path = os.path.join(d, f)
            for node in ast.walk(ast.parse(open(path).read(), path)):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    names = [node.module] + [f"{node.module}.{a.name}" for a in node.names
                                             if f"{node.module}.{a.name}" in mods]
                for n in names:
                    if n.split(".")[0] in PKGS and any(s.startswith("_") for s in n.split(".")[1:]):
                        problems.append(f"{os.path.relpath(path, root)}:{node.lineno}: test imports the "
                                        f"private module {n}")
    return problems, {"modules": len(mods), "imports": n_total, "function_local": n_local}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = argv[0] if argv else os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir)
    problems, st = check(root)
    for p in problems:
        print(p)
    print(f"{st['modules']} modules, {st['imports']} project imports "
          f"({st['function_local']} function-local): {len(problems)} violation(s)")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
