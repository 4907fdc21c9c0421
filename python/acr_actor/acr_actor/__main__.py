import os

# The actor is single-threaded by design (one core per actor, as the Rust actor): numpy's BLAS
# must not start a thread pool of its own for the policy's small products. Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from acr_actor.cli import main  # noqa: E402

raise SystemExit(main())
