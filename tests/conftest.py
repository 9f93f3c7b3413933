"""Shared pytest setup: float32 product code, small shared compiled functions, one on-disk
cache of compiled programs for the whole run, and the release of each test module's compiled
programs."""

import gc
import os
import pathlib
import warnings

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)


def _compilation_cache():
    """JAX's persistent compilation cache, set before JAX is imported, through the environment,
    so that the CLI subprocesses and pytest-xdist workers of the run share it.

    Most of the suite's time is XLA compilation of the same few smoke-size programs in many
    modules (a module's programs are released when it ends, below; a subprocess starts empty).
    With the cache, a program compiled once in the run is loaded again (the same HLO and
    compiler give the same executable, so results are unchanged). On a fresh clone the cache
    starts empty; it lives in the git-ignored ``.jax_cache/`` of the checkout, so a later run
    starts warm. ``DARL_TEST_JAX_CACHE=PATH`` puts it elsewhere, ``DARL_TEST_JAX_CACHE=off``
    compiles everything afresh. The size bound (2 GiB, least recently used out first) also
    makes JAX lock the directory, so concurrent workers never read a half-written entry.
    Measured in docs/test-suite.md."""
    where = os.environ.get("DARL_TEST_JAX_CACHE", "")
    if where.lower() == "off":
        return
    path = pathlib.Path(where) if where else pathlib.Path(__file__).parents[1] / ".jax_cache"
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(path.resolve()))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(2 << 30))


_compilation_cache()

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Every XLA CPU executable holds memory mappings while JAX caches it. The whole default
    suite in one process passed Linux's default ``vm.max_map_count`` (65530) near its end
    (57.8k maps at 97%, measured 2026-12-15) and crashed inside the compiler. So each module's
    programs are released when the module ends; compiled functions stay shared within one."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="module")
def ray_instance():
    """A local Ray instance for one test module (2 CPUs, no dashboard); skips without Ray."""
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with warnings.catch_warnings():  # Ray starts its processes by fork + exec
        warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
        ray.init(
            address="local",
            num_cpus=2,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
        )
    yield ray
    ray.shutdown()
