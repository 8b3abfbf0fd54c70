"""Running a call in a forked child, so that a stateful C library (libespeak-ng, pocketsphinx) always starts from
the same pristine state the parent set up: the output depends on the input only, not on what was processed
before in the same process."""
from __future__ import annotations

import os
import pickle


def run_isolated(fn, *args):
    """fn(*args) in a forked child; returns its result or re-raises its exception in the parent."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: never returns
        os.close(r)
        try:
            try:
                payload = pickle.dumps(("ok", fn(*args)))
            except BaseException as e:  # noqa: BLE001 - everything goes back to the parent
                try:
                    payload = pickle.dumps(("err", e))
                except Exception:  # noqa: BLE001 - an exception that does not pickle
                    payload = pickle.dumps(("err", RuntimeError(f"{type(e).__name__}: {e}")))
            with os.fdopen(w, "wb") as f:
                f.write(payload)
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    if not data:
        raise RuntimeError(f"isolated call {getattr(fn, '__name__', fn)} died without a result")
    status, value = pickle.loads(data)
    if status != "ok":
        raise value
    return value
