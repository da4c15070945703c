# numba's type objects (uint32, intp, ...), used in compiled code's signatures.
from typing import Any

def __getattr__(name: str) -> Any: ...
