"""Shared pytest setup: float32 product code, small shared compiled functions, and the
release of each test module's compiled programs."""

import gc
import os
import warnings

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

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
