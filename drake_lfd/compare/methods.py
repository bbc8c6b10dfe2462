"""Registry of the methods compared on the 2-D benchmark."""

from __future__ import annotations

from drake_lfd.compare.base import Method
from drake_lfd.errors import DrakeLfdError

#: Every method, ours first, in the order of the paper's Table 1.
METHOD_NAMES = ("ours", "tp-gpr", "tp-gmm", "tp-promp", "syn-tp-gmm")

#: Rows that are not compared methods: ``frame-blend`` (the demonstration carried
#: rigidly by the frames, no learning) and ``syn-tp-gmm-adapt`` (Syn. TP-GMM with its
#: synthetic demonstrations made at adaptation, for the timing the paper reports).
REFERENCE_NAMES = ("frame-blend", "syn-tp-gmm-adapt")

#: Every name :func:`make_method` accepts.
ALL_NAMES = METHOD_NAMES + REFERENCE_NAMES


def _classes():
    from drake_lfd.compare.frame_blend import FrameBlendReference
    from drake_lfd.compare.ours import Ours
    from drake_lfd.compare.syn_tp_gmm import SynTPGMM, SynTPGMMAtAdaptation
    from drake_lfd.compare.tp_gmm import TPGMM
    from drake_lfd.compare.tp_gpr import TPGPR
    from drake_lfd.compare.tp_promp import TPProMP

    return {"ours": Ours, "tp-gpr": TPGPR, "tp-gmm": TPGMM, "tp-promp": TPProMP,
            "syn-tp-gmm": SynTPGMM, "frame-blend": FrameBlendReference,
            "syn-tp-gmm-adapt": SynTPGMMAtAdaptation}


def check_method_names(names) -> tuple[str, ...]:
    """Validate method names and return them as a tuple."""
    names = tuple(names)
    unknown = [n for n in names if n not in ALL_NAMES]
    if unknown:
        raise DrakeLfdError(f"unknown method name(s) {unknown}; known: {list(ALL_NAMES)}")
    if not names:
        raise DrakeLfdError("at least one method is needed")
    return names


def make_method(name: str, **kwargs) -> Method:
    """A new, unfitted method by name.

    Parameters
    ----------
    name : str
        One of :data:`METHOD_NAMES` or :data:`REFERENCE_NAMES`.
    **kwargs
        Hyperparameters passed to the method's constructor (e.g. ``seed``).

    Returns
    -------
    Method
        With ``fit(t, demo)``, ``adapt(start, goal)`` and
        ``adapt_with_cov(start, goal)``.

    Raises
    ------
    DrakeLfdError
        If the name is unknown.
    """
    check_method_names([name])
    return _classes()[name](**kwargs)
