"""What a Dask worker must share with the client: the same berry-edge code.

`installation()` is sent to every worker by value (the client registers this module with
cloudpickle's pickle-by-value), so it runs on a worker that cannot import berry-edge too and
reports that instead of failing to unpickle. It imports nothing of berry-edge at module
level for the same reason. The scheduler is probed too: it unpickles the task graph, which
holds berry-edge's objects.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def installation() -> str:
    """'berry-edge VERSION (code DIGEST)': the version and a digest of the package's Python
    sources (two checkouts of one version differ in it), or what stops the import."""
    try:
        import berry_edge
    except Exception as exc:  # any import failure is what the client reports
        return f"no berry-edge ({type(exc).__name__}: {exc})"
    code = getattr(berry_edge, "_probed_code", None)
    if code is None:  # once per process: the code it runs, even if the files change later
        root = Path(berry_edge.__file__).parent
        digest = hashlib.sha256()
        for path in sorted(root.rglob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(path.read_bytes())
        code = berry_edge._probed_code = digest.hexdigest()[:12]
    return f"berry-edge {berry_edge.__version__} (code {code})"
