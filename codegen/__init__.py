"""Code generator: the symbolic model emitted as C and compiled (run ``python -m codegen``)."""
