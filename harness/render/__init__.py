"""Running renderers: POV-Ray (sandboxed), the Dask backend, the render cache, forward, successive orders, tables, Cycles."""
