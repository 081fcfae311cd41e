"""Compile the NMPCs' CasADi functions (objective, residuals and Jacobian) to C.

CasADi's virtual machine spends about half of a Gauss-Newton iteration interpreting the MX
graph around the generated dynamics; emitted as C (which calls the generated library's
functions by name) and called through ctypes, an iteration costs about 2.5x less. The C is
cached under ``generated/nlp/`` by its hash, so a configuration compiles once.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import casadi as ca

from biped_codegen.compiled import CFunction, CompiledModel, LibraryError

#: Compiler flags of the NMPC functions (part of the cache key, with the compiler).
CFLAGS = ("-O1", "-fPIC", "-shared")


def _spec(f: ca.Function) -> dict:
    return {
        "in": [[f.name_in(i), f.size1_in(i), f.size2_in(i)] for i in range(f.n_in())],
        "out": [[f.name_out(i), f.size1_out(i), f.size2_out(i)] for i in range(f.n_out())],
    }


def _build(model: CompiledModel, name: str, fns: list[ca.Function]) -> Path:
    """C source -> shared library in the cache (skipped when present); returns its path."""
    cache = model.folder / "nlp"
    cache.mkdir(exist_ok=True)
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in fns:
        gen.add(f)
    text = gen.dump()
    runtime = (model.folder / "runtime.c").read_text()
    cc = os.environ.get("CC", "cc")
    key = hashlib.sha256(
        (text + runtime + model.manifest["library_sha256"] + cc + " ".join(CFLAGS)).encode()
    ).hexdigest()[:16]
    lib = cache / f"{name}-{key}.so"
    if lib.exists():
        return lib
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        src = Path(tmp) / f"{name}.c"
        src.write_text(text)
        out = Path(tmp) / lib.name
        cmd = [cc, *CFLAGS, str(src),
               str(model.folder / "runtime.c"), "-o", str(out), f"-L{model.folder}",
               f"-l:{model.library_path.name}", f"-Wl,-rpath,{model.folder}", "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise LibraryError(f"compiling the NMPC functions failed:\n{' '.join(cmd)}\n"
                               f"{res.stderr[-2000:]}")
        os.replace(out, lib)
    return lib


def compile_all(model: CompiledModel, groups: dict[str, list[ca.Function]]) -> dict:
    """Compile each group of functions (one C file each, in parallel); returns
    {function name: CFunction}. Outputs must be dense."""
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        paths = dict(zip(groups, pool.map(lambda kv: _build(model, *kv), groups.items()),
                         strict=True))
    out = {}
    for name, fns in groups.items():
        lib = ctypes.CDLL(str(paths[name]))
        for f in fns:
            out[f.name()] = CFunction(lib, f.name(), _spec(f))
    return out
