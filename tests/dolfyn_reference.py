"""What dolfyn reads from PD0 files, as JSON on stdout: the reference tests/test_pd0.py compares
the project's decoder with, value for value.

Run in the side venv ``./dev setup`` makes for it (``.venv-dolfyn``: numpy<2, scipy<1.14,
dolfyn 1.0.2), never in the project's venv: dolfyn (1.0.2 as 1.3.0) does not import with numpy 2
(it names np.RankWarning and np.NaN) nor with scipy >= 1.14 (scipy.integrate.cumtrapz). It
imports nothing of the project, so the two readers share no code.

    .venv-dolfyn/bin/python tests/dolfyn_reference.py FILE [FILE ...]

prints ``{"dolfyn": VERSION, "files": {NAME: {...} | {"error": "..."}}}``: per file, dolfyn's
variables as read (units as dolfyn gives them: degrees, m, m/s, raw counts), or the error dolfyn
raised on it.
"""
from __future__ import annotations

import contextlib
import json
import sys
import warnings
from pathlib import Path

# per ensemble (time) -> list; per ensemble and beam (beam, time) -> list of lists;
# per cell, beam and ensemble (beam, range, time) -> nested lists
PER_ENSEMBLE = ("number", "heading_std", "pitch_std", "roll_std", "heading", "pitch", "roll", "temp",
                "c_sound", "depth", "salinity")
PER_BEAM = ("dist_bt", "vel_bt", "corr_bt", "amp_bt", "prcnt_gd_bt")
PER_CELL = ("vel", "corr", "amp", "prcnt_gd")


def _plain(a):
    """A numpy array as nested lists, NaN as None (JSON has no NaN)."""
    import numpy as np
    a = np.asarray(a, dtype=float)
    return np.where(np.isnan(a), None, a).tolist()


def read(path: Path) -> dict:
    import dolfyn
    try:
        # dolfyn prints its progress ("Reading file ...") on stdout, which carries the JSON
        with warnings.catch_warnings(), contextlib.redirect_stdout(sys.stderr):
            warnings.simplefilter("ignore")
            ds = dolfyn.read(str(path))
    except Exception as e:  # dolfyn's own failure on this file is the answer for it
        return {"error": f"{type(e).__name__}: {e}"}
    out = {"n_ensembles": int(ds.sizes["time"]), "coord_sys": str(ds.attrs.get("coord_sys")),
           "range": _plain(ds["range"].values)}
    for names in (PER_ENSEMBLE, PER_BEAM, PER_CELL):
        for k in names:
            if k in ds:
                out[k] = _plain(ds[k].values)
    return out


def main(argv: list[str]) -> int:
    import dolfyn
    files = {Path(p).name: read(Path(p)) for p in argv}
    json.dump({"dolfyn": dolfyn.__version__, "files": files}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
