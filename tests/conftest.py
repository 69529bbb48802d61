"""Session set-up of the test suite.

The suite is compile-bound (hundreds of small XLA programs, most of them run for well under a
second), so it compiles with XLA's backend optimisation level 0, which halves the compile time
at a small cost in run time (docs/testing.md). The tests compare the same program run twice
bitwise and different programs within float32-rounding tolerances, both of which hold at any
optimisation level. ``C2E_TEST_XLA_OPT=default`` keeps XLA's default level (`make
test-portable` does). Subprocesses started by the tests inherit the setting through
``XLA_FLAGS``. This must run before JAX is imported, which conftest.py does.
"""

import os

if os.environ.get("C2E_TEST_XLA_OPT", "0") != "default":
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()


import jax  # noqa: E402  (after XLA_FLAGS is set)
import pytest  # noqa: E402


@pytest.fixture
def x64():
    """float64 inside one test (a context, not a global config flip: the other modules keep
    float32); a module opts in with ``pytestmark = pytest.mark.usefixtures("x64")``."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def x64_module():
    """float64 for a whole module (its module-scoped fixtures included)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module. One process compiles thousands of
    small XLA:CPU executables over the suite, each holding its own memory mappings; with all
    of them kept, XLA segfaulted while compiling the next one (twice at
    tests/test_env_render.py after 205 tests), most likely at the kernel's per-process mapping
    limit (vm.max_map_count, 65,530 here; the peak with this fixture: 19,593). Programs shared
    between tests are shared within a module, so this costs little recompilation."""
    yield
    jax.clear_caches()


# ----------------------------------------------------------------- the learner contract's fixtures


@pytest.fixture
def fake_registered(monkeypatch):
    """A fake learner registered under `contract_cases.FAKE_NAME` for the test (the registry
    restored after)."""
    import train_fakes
    from contract_cases import FAKE_NAME

    from c2e_jax import algos

    reg = dict(algos.registry())
    reg[FAKE_NAME] = algos.Algo(FAKE_NAME, train_fakes.LEARNER, {}, "contract-test fake")
    monkeypatch.setattr(algos, "_REGISTRY", reg)
    return train_fakes.LEARNER


@pytest.fixture
def contract_algo(request, fake_registered):
    """(registry name, learner) of a contract case (parametrised indirectly)."""
    from c2e_jax import algos

    return request.param, algos.get(request.param).learner
