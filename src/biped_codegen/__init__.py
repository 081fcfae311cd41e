"""biped_codegen: a planar five-link biped as compiled C, with a hybrid plant and NMPC.

Public entry points::

    from biped_codegen import load_model, default_params, relabel
"""

from biped_codegen.compiled import CompiledModel, LibraryError, load_model
from biped_codegen.params import Limits, Params, ParamsError, default_limits, default_params
from biped_codegen.relabel import Swap, relabel

__all__ = [
    "CompiledModel",
    "LibraryError",
    "Limits",
    "Params",
    "ParamsError",
    "Swap",
    "default_limits",
    "default_params",
    "load_model",
    "relabel",
]
__version__ = "0.1.0"
