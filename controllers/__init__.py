"""controllers: design toolchain (synthesis, reduction, discretisation, comparison).

Kept import-light: python-control is imported by the modules that need it, so the runtime can
locate ``controllers/artifacts`` without loading it.
"""
