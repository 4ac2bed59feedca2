"""Writing the tests' edited logs fast: a 12 s log at 1 kHz (12 000 rows, 19 columns) takes pandas' ``to_csv`` 1.6-1.9 s
on the shared 2-core machine, Arrow's C++ writer 0.2 s, with the same numbers (its shortest round-trip form of each
double: read back, every value is the one written; ``tests/test_plausibility.py::test_the_fast_csv_writer_is_exact``)."""

from __future__ import annotations

import pandas as pd


def write_csv(df: pd.DataFrame, path) -> None:
    """``df`` as CSV at ``path`` (no index), every number exactly; columns that are not all numbers (a test's
    text or booleans) go through pandas' writer with ``%.17g``, as before."""
    if all(pd.api.types.is_numeric_dtype(t) and not pd.api.types.is_bool_dtype(t) for t in df.dtypes):
        import pyarrow as pa
        import pyarrow.csv as pc

        pc.write_csv(pa.Table.from_pandas(df, preserve_index=False), str(path))
    else:
        df.to_csv(path, index=False, float_format="%.17g")
