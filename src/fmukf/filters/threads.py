"""``threads = N``: a filter's batches on N FMU instances of the compiled core.

The sigma points of a UKF or SR-UKF step and the finite-difference columns of an EKF
step (where its route propagates a batch) go through the FMU on ``N`` instances, one
thread each (:mod:`fmukf.engine.threads`), bit for bit as on one. The instances belong
to the model's compiled core, so every filter on one model runs on the count the last
filter made on it asked for (results do not depend on it). Where the core does not run
the filter, or the plant cannot take more instances, ``threads > 1`` is refused with the
reason; ``threads = 1`` is always accepted.
"""

from __future__ import annotations

from fmukf.engine.threads import check_threads

__all__ = ["check_threads", "use_threads"]


def use_threads(filt, n: int) -> None:
    """Run ``filt``'s batches on ``n`` instances; ``ValueError`` with the reason where
    ``n > 1`` does not apply (the compiled core does not run the filter, the FMU can be
    instantiated only once, a plant with events or estimated parameters)."""
    n = check_threads(n)
    model = filt.model
    if n == 1:
        kernel = getattr(model, "_engine_kernel", None)
        if getattr(kernel, "threads", 1) != 1:
            kernel.use_threads(1)
        filt.threads = 1
        return
    from fmukf.filters.compiled import refusal

    why = refusal(filt)
    if why is None:
        kernel = model.compiled_kernel()
        if kernel is None or not hasattr(kernel, "use_threads"):
            why = "the model's compiled kernel runs on one instance"
    if why is not None:
        raise ValueError(f"threads = {n} needs the compiled core (the Python path would need "
                         f"thread-safe FMU instances), which does not run this filter: {why}")
    kernel.use_threads(n)
    filt.threads = n
