"""The instruction counter's reading of callgrind_annotate (valgrind itself is not needed)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import count_instructions  # noqa: E402

ANNOTATED = """\
--------------------------------------------------------------------------------
Ir                      file:function
--------------------------------------------------------------------------------
1,000,000 (100.0%)  PROGRAM TOTALS

--------------------------------------------------------------------------------
  400,000 (40.00%)  ???:QDLDL_Lsolve [/v/site-packages/osqp/ext_builtin.so]
  250,000 (25.00%)  ???:ufunc_generic_fastcall [/v/site-packages/numpy/_core/_umath.so]
  200,000 (20.00%)  /b/Python-3.11.7/Python/ceval.c:_PyEval_EvalFrame [/p/libpython3.11.so]
   50,000 ( 5.00%)  /tmp/b/Python-3.11.7/./Include/object.h:tupledealloc
   90,000 ( 9.00%)  ./math/../sysdeps/ieee754/dbl-64/e_exp.c:__ieee754_exp_fma
   10,000 ( 1.00%)  ???:GEOSIntersection [/v/site-packages/shapely.libs/libgeos.so]
"""


def test_instructions_are_split_by_where_they_ran_and_add_up_to_the_total():
    parts = count_instructions.parts_of(ANNOTATED)
    assert parts == {"osqp": 400_000, "numpy": 250_000, "python": 250_000, "other": 100_000,
                     "total": 1_000_000}
    assert sum(v for k, v in parts.items() if k != "total") == parts["total"]
