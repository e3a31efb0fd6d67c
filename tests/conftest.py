"""Shared test fixtures."""

import functools
import importlib.util
import sys
from pathlib import Path

import pytest
import torch as th

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@functools.cache
def _load_benchmark(stem: str):
    # Registered in sys.modules before it runs: its dataclasses look their module up there.
    spec = importlib.util.spec_from_file_location(f"{stem}_benchmark", BENCHMARKS / f"{stem}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def benchmark_module():
    """``load(stem)``: the script ``benchmarks/<stem>.py`` as a module (loaded once per session)."""
    return _load_benchmark


@pytest.fixture
def one_torch_thread():
    """Tiny networks run faster on one thread, and the test machine is shared."""
    previous = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(previous)
