"""Finding the public HumEnv package and building its environment (the optional dependency, in one place).

HumEnv is CC BY-NC 4.0 and installs from its public source only (github.com/facebookresearch/humenv); the
PyPI name `humenv` is an unrelated package, so availability means: `import humenv` works *and* it has
`make_humenv`.
"""

from __future__ import annotations

import importlib
from typing import Any


def humenv_status() -> tuple[bool, str]:
    """(available, reason): whether the public HumEnv package is importable, and why not."""
    try:
        module = importlib.import_module("humenv")
    except ImportError as exc:
        return False, f"humenv is not installed ({exc}); install it from its public source, not PyPI"
    if not hasattr(module, "make_humenv"):
        return False, "the installed `humenv` has no make_humenv: it is the unrelated PyPI package"
    return True, "humenv available"


def make_humenv_env(kwargs: dict[str, Any]) -> Any:
    """HumEnv's own environment for `kwargs` (as `make_humenv(num_envs=1, **kwargs)`), unwrapped."""
    ok, reason = humenv_status()
    if not ok:
        raise ImportError(f"the humenv backend needs HumEnv: {reason}")
    import humenv

    env, _ = humenv.make_humenv(num_envs=1, **kwargs)
    return env.unwrapped
