"""The CPython extension ``_biped_ext``: the generated functions' single-state calls without
ctypes (emitted and compiled by ``python -m codegen``; never edited by hand).

Each function of the library whose inputs are all vectors gets a ``METH_FASTCALL`` wrapper:
``name(*args) -> tuple of arrays``, or ``None`` when an argument is not a float64,
C-contiguous 1-D ``numpy.ndarray`` of the port's length (the caller then takes the ctypes
path, which handles batches, lists and the error messages). A NaN or infinity raises
``ValueError`` naming the argument, as the ctypes path does. Outputs are new arrays, vectors
1-D and matrices (rows, cols) in Fortran order (CasADi's column-major storage).
"""

from __future__ import annotations

import sysconfig
from pathlib import Path

#: The extension module's name (``PyInit__biped_ext``).
MODULE = "_biped_ext"

_HEAD = r"""/* Emitted by codegen/extension.py (python -m codegen); do not edit. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>

typedef long long int ext_int;
typedef int (*ext_fn)(const double** arg, double** res, ext_int* iw, double* w, int mem);

#define EXT_MAX_IN 8
#define EXT_MAX_OUT 4

typedef struct {
    const char* name;
    ext_fn f;
    int n_in, n_out;
    const char* in_names[EXT_MAX_IN];
    npy_intp in_size[EXT_MAX_IN];
    npy_intp out_rows[EXT_MAX_OUT], out_cols[EXT_MAX_OUT];
    ext_int* iw;
    double* w;
} ext_entry;

static int ext_check = 1; /* finiteness check of the inputs (set_check, for benchmarks) */
static const double* ext_arg[@SZ_ARG@];
static double* ext_res[@SZ_RES@];

static PyObject* ext_call(ext_entry* e, PyObject* const* args, Py_ssize_t nargs) {
    PyObject* out;
    int i, k;
    if (nargs != e->n_in) Py_RETURN_NONE;
    for (i = 0; i < e->n_in; ++i) {
        PyArrayObject* a = (PyArrayObject*)args[i];
        if (!PyArray_CheckExact(args[i]) || PyArray_TYPE(a) != NPY_DOUBLE ||
            PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != e->in_size[i] ||
            !PyArray_ISCARRAY_RO(a) || !PyArray_ISNOTSWAPPED(a))
            Py_RETURN_NONE;
        ext_arg[i] = (const double*)PyArray_DATA(a);
    }
    if (ext_check) {
        for (i = 0; i < e->n_in; ++i) {
            const double* v = ext_arg[i];
            npy_intp j, n = e->in_size[i];
            for (j = 0; j < n; ++j) {
                if (!isfinite(v[j])) {
                    PyErr_Format(PyExc_ValueError, "%s: argument '%s' contains NaN or infinity",
                                 e->name, e->in_names[i]);
                    return NULL;
                }
            }
        }
    }
    out = PyTuple_New(e->n_out);
    if (!out) return NULL;
    for (k = 0; k < e->n_out; ++k) {
        PyObject* o;
        if (e->out_cols[k] == 1) {
            o = PyArray_SimpleNew(1, &e->out_rows[k], NPY_DOUBLE);
        } else {
            npy_intp dims[2] = {e->out_rows[k], e->out_cols[k]};
            o = PyArray_New(&PyArray_Type, 2, dims, NPY_DOUBLE, NULL, NULL, 0,
                            NPY_ARRAY_F_CONTIGUOUS, NULL);
        }
        if (!o) { Py_DECREF(out); return NULL; }
        PyTuple_SET_ITEM(out, k, o);
        ext_res[k] = (double*)PyArray_DATA((PyArrayObject*)o);
    }
    if (e->f(ext_arg, ext_res, e->iw, e->w, 0)) {
        Py_DECREF(out);
        PyErr_Format(PyExc_FloatingPointError, "%s: evaluation failed at batch element 0",
                     e->name);
        return NULL;
    }
    return out;
}

static PyObject* ext_set_check(PyObject* self, PyObject* flag) {
    int was = ext_check;
    ext_check = PyObject_IsTrue(flag);
    if (ext_check < 0) { ext_check = was; return NULL; }
    return PyBool_FromLong(was);
}
"""

_TAIL = r"""
static PyMethodDef ext_methods[] = {
@METHODS@
    {"set_check", (PyCFunction)ext_set_check, METH_O,
     "set_check(flag) -> previous: check the inputs for NaN/inf (default True)."},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef ext_module = {
    PyModuleDef_HEAD_INIT, "@MODULE@",
    "Single-state calls of the generated model (emitted by codegen/extension.py).", -1,
    ext_methods
};

PyMODINIT_FUNC PyInit_@MODULE@(void) {
    PyObject* m;
    import_array();
    m = PyModule_Create(&ext_module);
    if (m && PyModule_AddStringConstant(m, "SOURCE_HASH", "@SOURCE_HASH@") < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
"""


def eligible(spec: dict) -> bool:
    """Functions the extension wraps: every input a vector (and at most 8 in, 4 out)."""
    return (not spec.get("external_only") and all(c == 1 for _, _, c in spec["in"])
            and len(spec["in"]) <= 8 and len(spec["out"]) <= 4)


def extension_source(functions: dict[str, dict], work: dict[str, tuple[int, int, int, int]],
                     source_hash: str) -> str:
    """C of the extension. ``functions``: {name: manifest spec}; ``work``: {name: (sz_arg,
    sz_res, sz_iw, sz_w)} of each CasADi function."""
    names = [n for n, s in functions.items() if eligible(s)]
    sz_arg = max(work[n][0] for n in names)
    sz_res = max(work[n][1] for n in names)
    parts = [_HEAD.replace("@SZ_ARG@", str(sz_arg)).replace("@SZ_RES@", str(sz_res))]
    methods = []
    for n in names:
        spec = functions[n]
        _, _, sz_iw, sz_w = work[n]
        ins, outs = spec["in"], spec["out"]
        in_names = ", ".join(f'"{p[0]}"' for p in ins)
        in_size = ", ".join(str(p[1]) for p in ins)
        rows = ", ".join(str(p[1]) for p in outs)
        cols = ", ".join(str(p[2]) for p in outs)
        parts.append(
            f"int {n}(const double** arg, double** res, ext_int* iw, double* w, int mem);\n"
            f"static ext_int w_{n}_iw[{max(sz_iw, 1)}];\n"
            f"static double w_{n}_w[{max(sz_w, 1)}];\n"
            f'static ext_entry e_{n} = {{"{n}", {n}, {len(ins)}, {len(outs)}, {{{in_names}}}, '
            f"{{{in_size}}}, {{{rows}}}, {{{cols}}}, w_{n}_iw, w_{n}_w}};\n"
            f"static PyObject* w_{n}(PyObject* self, PyObject* const* args, Py_ssize_t n) {{\n"
            f"    return ext_call(&e_{n}, args, n);\n}}\n")
        sig = ", ".join(p[0] for p in ins)
        methods.append(f'    {{"{n}", (PyCFunction)(void(*)(void))w_{n}, METH_FASTCALL, '
                       f'"{n}({sig}) -> tuple, or None off the fast path."}},')
    parts.append(_TAIL.replace("@METHODS@", "\n".join(methods)).replace("@MODULE@", MODULE)
                 .replace("@SOURCE_HASH@", source_hash))
    return "\n".join(parts)


def extension_filename() -> str:
    """``_biped_ext`` + this Python's extension suffix."""
    return MODULE + (sysconfig.get_config_var("EXT_SUFFIX") or ".so")


def compile_command(cc: str, c_file: Path, out: Path, library: Path) -> list[str]:
    """The compiler command of the extension: the Python and numpy headers, linked against
    the model library in the same folder (rpath $ORIGIN)."""
    import numpy

    return [cc, "-O2", "-fPIC", "-shared", str(c_file),
            f"-I{sysconfig.get_paths()['include']}", f"-I{numpy.get_include()}",
            "-o", str(out), f"-L{library.parent}", f"-l:{library.name}",
            "-Wl,-rpath,$ORIGIN", "-lm"]
