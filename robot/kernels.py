"""numba's cache for a kernel that calls kernels of other files.

numba keys a cached kernel on its own file and bytecode, never on the kernels it calls and
compiles into itself: after an edit of one of those, the cache would keep loading the old
code. It does key on the values a kernel closes over, so such a kernel is made inside a
factory that closes over `sources_digest` of the files it compiles in, and it is compiled
again, once, whenever one of them changes.
"""

import hashlib
import pathlib
import sys


def sources_digest(*modules: str) -> int:
    """A 60-bit digest of the source files of `modules` (imported module names)."""
    digest = hashlib.sha256()
    for name in modules:
        file = sys.modules[name].__file__
        assert file is not None, name
        digest.update(pathlib.Path(file).read_bytes())
    return int.from_bytes(digest.digest()[:8], "little") >> 4
