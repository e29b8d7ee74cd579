"""Generate C code for CasADi functions once, compile it, and cache the shared library.

CasADi's virtual machines are convenient but slow for large expression graphs; compiled
code evaluates the multiple-shooting NLP several times faster. Compiling costs seconds, so
libraries are cached on disk by a hash of the functions' serialisation (plus the CasADi
version and compiler flags): the same problem structure is compiled once per machine.

The cache folder is ``$OCRL_CACHE`` or ``~/.cache/ocrl``; ``OCRL_CODEGEN=0`` disables code
generation everywhere (the virtual machines are used instead).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compiler_available", "codegen_enabled", "compile_functions", "compile_nlpsol"]

log = logging.getLogger(__name__)
FLAGS = ("-O2", "-fPIC", "-shared")


def cache_dir() -> Path:
    """Folder of the compiled libraries (created on demand)."""
    d = Path(os.environ.get("OCRL_CACHE", Path.home() / ".cache" / "ocrl")) / "codegen"
    d.mkdir(parents=True, exist_ok=True)
    return d


def compiler_available() -> str | None:
    """Path of a C compiler (``$CC``, gcc or cc), or None."""
    for c in (os.environ.get("CC"), "gcc", "cc"):
        if c and shutil.which(c):
            return shutil.which(c)
    return None


def codegen_enabled(mode: str | bool = "auto") -> bool:
    """Resolve a ``codegen`` option: True/False, or ``"auto"`` (on when a compiler exists)."""
    if os.environ.get("OCRL_CODEGEN", "1") == "0":
        return False
    if mode == "auto":
        return compiler_available() is not None
    if mode and compiler_available() is None:
        raise RuntimeError("codegen=True but no C compiler was found (set CC or install gcc)")
    return bool(mode)


def _key(parts: list[str]) -> str:
    h = hashlib.sha256()
    for p in [ca.__version__, *FLAGS, *parts]:
        h.update(p.encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


@contextlib.contextmanager
def _workdir(path: Path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


#: Generated C files larger than this (bytes) are compiled with -O1: gcc's -O2 time grows
#: faster than linearly with a function's size (measured on a 9 MB file: -O0 20 s, -O1 79 s,
#: -O2 ~170 s; a 1.7 MB IPOPT NLP: -O2 38 s, -O1 21 s), while the code's speed barely changes.
LARGE_SOURCE = 1_000_000


def compile_flags(size: int) -> list[str]:
    """The compiler flags for ``size`` bytes of generated C (:data:`FLAGS`, -O1 above :data:`LARGE_SOURCE`)."""
    return ["-O1" if size > LARGE_SOURCE else FLAGS[0], *FLAGS[1:]]


def _compile(c_file: Path, so_file: Path, what: str = "") -> None:
    cc = compiler_available()
    if cc is None:
        raise RuntimeError("no C compiler found for code generation")
    size = c_file.stat().st_size
    flags = compile_flags(size)
    tmp = so_file.with_suffix(f".{os.getpid()}.tmp.so")
    t0 = time.perf_counter()
    subprocess.run([cc, *flags, str(c_file), "-o", str(tmp), "-lm"], check=True, capture_output=True)
    os.replace(tmp, so_file)  # atomic: concurrent workers never load a half-written library
    took = time.perf_counter() - t0
    (log.warning if took > 5.0 else log.info)(
        "compiled %s (%.1f MB of C, %s) in %.1f s; cached as %s; codegen=False or OCRL_CODEGEN=0 turns "
        "compilation off", what or c_file.stem, size / 1e6, flags[0], took, so_file)


def compile_functions(functions: list[ca.Function], tag: str) -> list[ca.Function]:
    """Compiled (cached) versions of ``functions``, loaded with ``casadi.external``.

    Function names must be unique and valid C identifiers.
    """
    key = _key([f.serialize() for f in functions])
    so = cache_dir() / f"{tag}_{key}.so"
    if not so.exists():
        log.info("compiling %d CasADi functions for %s (once; cached in %s)", len(functions), tag, so.parent)
        with tempfile.TemporaryDirectory() as td, _workdir(Path(td)):
            gen = ca.CodeGenerator(f"{tag}_{key}.c")
            for f in functions:
                gen.add(f)
            gen.generate()
            _compile(Path(td) / f"{tag}_{key}.c", so, f"{len(functions)} CasADi function(s) of {tag}")
    return [ca.external(f.name(), str(so)) for f in functions]


def compile_nlpsol(name: str, plugin: str, nlp: dict, opts: dict, tag: str) -> ca.Function:
    """An ``nlpsol`` whose NLP functions (objective, constraints, derivatives) are compiled and cached."""
    fun = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    key = _key([fun.serialize(), plugin])
    so = cache_dir() / f"{tag}_{key}.so"
    if not so.exists():
        log.info("compiling the %s NLP of %s (once; cached in %s)", plugin, tag, so.parent)
        solver = ca.nlpsol(name, plugin, nlp, opts)
        with tempfile.TemporaryDirectory() as td, _workdir(Path(td)):
            solver.generate_dependencies(f"{tag}_{key}.c")
            _compile(Path(td) / f"{tag}_{key}.c", so, f"the {plugin} NLP of {tag}")
    return ca.nlpsol(name, plugin, str(so), opts)
