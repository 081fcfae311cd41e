"""The symbolic pipeline: derive (sympy) -> CasADi functions -> C files -> shared library.

Run as ``python -m codegen`` (``make codegen``). Nothing physical lives here: the model is in
``biped_codegen.symbolic``; this driver writes files, compiles and records the manifest.
An unchanged tree is detected from the manifest and nothing is done.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from biped_codegen.manifest import (  # noqa: E402
    LIBRARY_NAME,
    MANIFEST_NAME,
    file_sha256,
    generated_dir,
    hash_sources,
    read_manifest,
)
from codegen import extension  # noqa: E402

GENERATED = generated_dir()
BUILD = GENERATED / "build"

#: Files whose content defines the generated code; their hash is the manifest's source hash.
SOURCES = (
    "src/biped_codegen/params.py",
    "src/biped_codegen/manifest.py",
    "src/biped_codegen/symbolic/__init__.py",
    "src/biped_codegen/symbolic/derive.py",
    "src/biped_codegen/symbolic/functions.py",
    "codegen/__init__.py",
    "codegen/__main__.py",
    "codegen/build.py",
    "codegen/extension.py",
    "codegen/runtime.c",
)

#: Functions also saved as CasADi (``Function.save``) beside the library, for NMPCs that inline
#: the dynamics in their expression graph (no sympy at run time; control/nlp.py).
SAVED_FUNCTIONS = ("forward_dynamics", "dsp_dynamics", "base_reaction", "nmpc_outputs")
#: Their folder under generated/.
SAVED_DIR = "casadi"

#: Optimisation level per C file (all small enough for -O3 within seconds; a changed level
#: recompiles that file).
OPT_LEVEL = {
    "dynamics": "-O3",
    "kinematics": "-O3",
    "integrators": "-O3",
    "derivatives": "-O3",
    "runtime": "-O3",
}


def compiler() -> str:
    """The system C compiler (``$CC``, else cc)."""
    return os.environ.get("CC", "cc")


def source_hash() -> str:
    """sha256 over the derivation sources, in SOURCES order."""
    return hash_sources(ROOT, SOURCES)


def tool_versions() -> dict[str, str]:
    """Versions of everything that shapes the emitted code and the binary."""
    import casadi
    import numpy
    import sympy

    try:
        cc = subprocess.run(
            [compiler(), "--version"], capture_output=True, text=True, check=True
        ).stdout.splitlines()[0]
    except (OSError, subprocess.CalledProcessError, IndexError):
        cc = "unknown"
    return {
        "python": platform.python_version(),
        "sympy": sympy.__version__,
        "casadi": casadi.__version__,
        "numpy": numpy.__version__,
        "cc": cc,
    }


def up_to_date(manifest: dict | None, src_hash: str, tools: dict[str, str]) -> bool:
    """True when the library exists and was built from these sources with these tools."""
    if manifest is None or manifest.get("source_hash") != src_hash:
        return False
    if manifest.get("tools") != tools:
        return False
    lib = GENERATED / manifest.get("library", LIBRARY_NAME)
    if not (lib.exists() and file_sha256(lib) == manifest.get("library_sha256")):
        return False
    saved = manifest.get("casadi_functions")
    if saved is None or set(saved) != set(SAVED_FUNCTIONS):
        return False
    for entry in saved.values():  # rebuilt when deleted or changed
        path = GENERATED / entry["file"]
        if not (path.exists() and file_sha256(path) == entry["sha256"]):
            return False
    ext = manifest.get("extension")
    if ext is not None:  # rebuilt when deleted or changed
        path = GENERATED / ext["file"]
        return path.exists() and file_sha256(path) == ext["sha256"]
    return True


def _describe(f) -> dict:
    """Names and dense shapes of a CasADi function's inputs and outputs."""
    return {
        "in": [[f.name_in(i), f.size1_in(i), f.size2_in(i)] for i in range(f.n_in())],
        "out": [[f.name_out(i), f.size1_out(i), f.size2_out(i)] for i in range(f.n_out())],
    }


def _write_if_changed(path: Path, text: str) -> bool:
    if path.exists() and path.read_text() == text:
        return False
    path.write_text(text)
    return True


def _compile(c_file: Path, obj: Path, opt: str) -> tuple[str, float]:
    t0 = time.perf_counter()
    cmd = [compiler(), opt, "-fPIC", "-c", str(c_file), "-o", str(obj)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"codegen: compiling {c_file.name} failed:\n{' '.join(cmd)}\n{res.stderr}")
    return c_file.name, time.perf_counter() - t0


def _save_functions(groups: dict) -> dict[str, dict[str, str]]:
    """``Function.save`` of SAVED_FUNCTIONS into generated/casadi/ (rewritten only when the
    bytes change); returns their manifest entries {name: {file, sha256}}."""
    folder = GENERATED / SAVED_DIR
    folder.mkdir(exist_ok=True)
    by_name = {f.name(): f for fns in groups.values() for f in fns}
    out = {}
    for name in SAVED_FUNCTIONS:
        path = folder / f"{name}.casadi"
        tmp = path.with_name(path.name + ".tmp")
        by_name[name].save(str(tmp))
        if path.exists() and path.read_bytes() == tmp.read_bytes():
            tmp.unlink()
        else:
            os.replace(tmp, path)
        out[name] = {"file": f"{SAVED_DIR}/{path.name}", "sha256": file_sha256(path)}
    for old in folder.glob("*.casadi"):  # functions no longer saved
        if old.stem not in SAVED_FUNCTIONS:
            old.unlink()
    return out


def _build_extension(c_file: Path, functions: dict, work: dict, src_hash: str,
                     lib: Path) -> dict | None:
    """Emit and compile the CPython extension (codegen/extension.py) beside the library;
    returns its manifest entry, or None (with a warning) when it cannot be compiled, e.g.
    without the Python headers: the loader then uses ctypes alone."""
    _write_if_changed(c_file, extension.extension_source(functions, work, src_hash))
    out = GENERATED / extension.extension_filename()
    tmp = out.with_name(out.name + ".tmp")
    cmd = extension.compile_command(compiler(), c_file, tmp, lib)
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        print(f"codegen: warning: the CPython extension did not compile (the ctypes path "
              f"stays):\n{' '.join(cmd)}\n{res.stderr[-2000:]}", file=sys.stderr)
        out.unlink(missing_ok=True)
        return None
    os.replace(tmp, out)
    return {"module": extension.MODULE, "file": out.name, "c_file": c_file.name,
            "sha256": file_sha256(out)}


def build(force: bool = False, jobs: int | None = None) -> int:
    """Run the pipeline; returns 0. Prints the time of each stage."""
    t_start = time.perf_counter()
    src_hash = source_hash()
    tools = tool_versions()
    manifest = read_manifest(GENERATED)
    if not force and up_to_date(manifest, src_hash, tools):
        print(
            f"codegen: up to date (sources {src_hash[:12]}), nothing to do "
            f"[{time.perf_counter() - t_start:.2f} s]"
        )
        return 0

    import casadi as ca

    from biped_codegen.params import PARAM_LAYOUT
    from biped_codegen.symbolic.derive import derive
    from biped_codegen.symbolic.functions import N_SUBSTEPS, build_functions

    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    model = derive()
    stages["derive (sympy)"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    groups = build_functions(model)
    stages["casadi functions"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    GENERATED.mkdir(exist_ok=True)
    BUILD.mkdir(exist_ok=True)
    functions: dict[str, dict] = {}
    work: dict[str, tuple[int, int, int, int]] = {}
    c_files: dict[str, Path] = {}
    for group, fns in groups.items():
        gen = ca.CodeGenerator(f"{group}.c", {"with_header": False, "verbose": False})
        for f in fns:
            gen.add(f)
            functions[f.name()] = {**_describe(f), "file": f"{group}.c"}
            work[f.name()] = (f.sz_arg(), f.sz_res(), f.sz_iw(), f.sz_w())
            if group == "derivatives":  # sparse outputs: for casadi.external only
                functions[f.name()]["external_only"] = True
        path = GENERATED / f"{group}.c"
        _write_if_changed(path, gen.dump())
        c_files[group] = path
    runtime = GENERATED / "runtime.c"
    _write_if_changed(runtime, (ROOT / "codegen" / "runtime.c").read_text())
    c_files["runtime"] = runtime
    ext_c = GENERATED / f"{extension.MODULE}.c"
    for old in GENERATED.glob("*.c"):  # files of groups that no longer exist
        if old not in c_files.values() and old != ext_c:
            old.unlink()
            (BUILD / f"{old.stem}.o").unlink(missing_ok=True)
    stages["emit C"] = time.perf_counter() - t0

    # Compile only the files whose text changed since their object was built.
    t0 = time.perf_counter()
    old_hashes = (manifest or {}).get("c_files", {})
    old_flags = (manifest or {}).get("c_flags", {})
    c_hashes = {name: file_sha256(path) for name, path in c_files.items()}
    c_flags = {name: OPT_LEVEL.get(name, "-O2") for name in c_files}
    todo = []
    for name, path in c_files.items():
        obj = BUILD / f"{name}.o"
        if (force or not obj.exists() or old_hashes.get(name) != c_hashes[name]
                or old_flags.get(name) != c_flags[name]):
            todo.append((path, obj, c_flags[name]))
    with ThreadPoolExecutor(max_workers=jobs or os.cpu_count() or 2) as pool:
        for name, dt in pool.map(lambda a: _compile(*a), todo):
            print(f"  compiled {name:<16} {dt:6.2f} s")
    lib_tmp = GENERATED / (LIBRARY_NAME + ".tmp")
    objs = [str(BUILD / f"{n}.o") for n in c_files]
    cmd = [compiler(), "-O3", "-fPIC", "-shared", *objs, "-o", str(lib_tmp), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"codegen: linking failed:\n{' '.join(cmd)}\n{res.stderr}")
    lib = GENERATED / LIBRARY_NAME
    os.replace(lib_tmp, lib)
    stages[f"compile ({len(todo)} of {len(c_files)} files) + link"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    saved = _save_functions(groups)
    stages["save CasADi functions"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    ext_info = _build_extension(ext_c, functions, work, src_hash, lib)
    stages["CPython extension"] = time.perf_counter() - t0

    new_manifest = {
        "comment": "Written by `make codegen`; do not edit. The loader refuses a library "
        "whose sources differ from source_hash.",
        "source_hash": src_hash,
        "sources": list(SOURCES),
        "tools": tools,
        "param_layout": list(PARAM_LAYOUT),
        "n_substeps": N_SUBSTEPS,
        "library": LIBRARY_NAME,
        "library_sha256": file_sha256(lib),
        "c_files": c_hashes,
        "c_flags": c_flags,
        "c_bytes": {name: path.stat().st_size for name, path in c_files.items()},
        "functions": functions,
        "extension": ext_info,
        "casadi_functions": saved,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    tmp = GENERATED / (MANIFEST_NAME + ".tmp")
    tmp.write_text(json.dumps(new_manifest, indent=1) + "\n")
    os.replace(tmp, GENERATED / MANIFEST_NAME)

    for name, dt in stages.items():
        print(f"codegen: {name:<34} {dt:7.2f} s")
    total_kb = sum(new_manifest["c_bytes"].values()) / 1024
    print(
        f"codegen: done in {time.perf_counter() - t_start:.2f} s -> {lib.relative_to(ROOT)} "
        f"({len(functions)} functions, {total_kb:.0f} kB of C)"
    )
    return 0


def clean() -> None:
    """Remove everything generated (keeps generated/README.md)."""
    for path in GENERATED.iterdir():
        if path.name == "README.md":
            continue
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m codegen", description=__doc__)
    ap.add_argument("--force", action="store_true", help="rebuild even when up to date")
    ap.add_argument("--clean", action="store_true", help="delete generated files and exit")
    ap.add_argument("-j", "--jobs", type=int, default=None, help="parallel compiler jobs")
    args = ap.parse_args(argv)
    if args.clean:
        clean()
        return 0
    return build(force=args.force, jobs=args.jobs)
