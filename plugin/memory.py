"""Peak memory of an adjustment, estimated before it runs, and the memory there is.

The estimate (bytes) is a formula in the block's sizes, calibrated on the
measured peaks of ``analyse`` (the default analysis of ``orthoap adjust``, with
covariance; peak resident size VmHWM less the resident size before it) of six
simulated blocks: 36-200 images, 10 000-234 000 image points, 0, 12 and 44 APs
(measured 21-774 MB):

    fit  = E + A · n_obs + F · n_obs · n_ap          (E 8.8 MB, A 1240 B, F 86 B)
    peak ≈ MARGIN · fit + E_COMPILED                 (MARGIN 1.2, E_COMPILED 110 MB)

E_COMPILED is what numba and the compiled loops add once per process (measured
106 MB), loaded lazily with the first normal equations since the calibration.

The measured peaks lay within −8 % / +8 % of the fit, so the estimate (fit ×
1.2) was above every measured peak. Points and images were in a fixed ratio
to the observations in the calibration (about 3 observations per point, 200-
3000 per image), so their cost is in A; a block with far longer tracks needs
less. ``check_fits`` refuses a block whose estimate exceeds the limit:
``--memory-limit`` / ``ORTHOAP_MEMORY_LIMIT`` when given, else the memory
available now (``MemAvailable`` in /proc/meminfo, or ``os.sysconf`` pages).
"""

from __future__ import annotations

import os
import re

from .errors import EnvironmentFault, OptionsError

__all__ = ["estimate_peak_bytes", "available_bytes", "parse_size", "memory_limit", "check_fits", "format_bytes"]

A_OBS = 1240.0  # bytes per image observation (Jacobian rows, residuals, redundancy numbers, w-tests)
F_OBS_AP = 86.0  # bytes per observation and AP (AP columns of the Jacobian, effects of the APs)
E_FIXED = 8.8e6  # bytes: work arrays independent of the size
# numba and LLVM with orthoap's compiled loops, loaded with the first normal equations (measured: +106 MB);
# added after the calibration above, which predates them
E_COMPILED = 110e6
MARGIN = 1.2  # the estimate is the fit times this (measured peaks lay within ±8 % of the fit)

ENV = "ORTHOAP_MEMORY_LIMIT"


def estimate_peak_bytes(n_obs: int, n_points: int, n_images: int, n_ap: int) -> float:
    """Estimated peak memory (bytes) of ``analyse`` on a block of these sizes (module docstring).

    ``n_points`` and ``n_images`` are accepted for the call's sake; in the calibration their cost was
    proportional to ``n_obs`` and is counted there.
    """
    return MARGIN * (E_FIXED + A_OBS * n_obs + F_OBS_AP * n_obs * n_ap) + E_COMPILED


def available_bytes() -> int | None:
    """Memory available to a new allocation now (bytes), or None when the system does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def parse_size(text: str, option: str = "--memory-limit") -> int:
    """'4G', '800M', '1.5GB', '1000000' → bytes (binary units)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([KMGT]?)(I?B)?\s*", str(text), flags=re.IGNORECASE)
    if not m or float(m.group(1)) <= 0:
        raise OptionsError(f"{option} expects a positive size such as 4G, 800M or 1000000 (bytes), got {text!r}")
    return int(float(m.group(1)) * _UNITS[m.group(2).upper()])


def memory_limit(given: str | int | None = None) -> int | None:
    """The user's limit in bytes: ``given`` (option), else $ORTHOAP_MEMORY_LIMIT, else None."""
    if given is not None:
        return given if isinstance(given, int) else parse_size(given)
    env = os.environ.get(ENV)
    return parse_size(env, f"${ENV}") if env else None


def format_bytes(n: float) -> str:
    for unit, size in (("GB", 1024**3), ("MB", 1024**2)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1024:.0f} kB"


def check_fits(n_obs: int, n_points: int, n_images: int, n_ap: int, limit: str | int | None = None) -> float:
    """Raise ``EnvironmentFault`` when the estimated peak exceeds the limit or the available memory; the estimate."""
    need = estimate_peak_bytes(n_obs, n_points, n_images, n_ap)
    user = memory_limit(limit)
    have = user if user is not None else available_bytes()
    if have is not None and need > have:
        where = "the memory limit" if user is not None else "the memory available now"
        raise EnvironmentFault(
            f"this block needs about {format_bytes(need)} (estimate: {n_images} images, {n_points} points, "
            f"{n_obs} image points, {n_ap} APs), more than {where} ({format_bytes(have)}); fix: thin the tie points "
            "(--max-points, e.g. half of them), use a smaller AP set (ebner12 instead of grun44), or raise "
            f"--memory-limit / ${ENV}"
        )
    return need
