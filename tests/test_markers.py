"""The test suite's own promises: gl43 tests skip on a 3.3 context, the gl43 methods are the ones a 3.3
context refuses, and no test session touches the repository's reference cache."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from caustics.errors import InputError
from conftest import GL43_METHODS, Context33, gl43_skip_reason

CONFTEST = Path(__file__).with_name("conftest.py")


def test_gl43_methods_are_the_ones_a_3_3_context_refuses(gl):
    from caustics.methods import REGISTRY, MethodParams
    refused = set()
    for name, cls in REGISTRY.items():
        try:
            cls.check_fits(Context33(gl), 32, MethodParams(radius=2))
        except InputError as e:
            assert "4.3" in str(e), e
            refused.add(name)
    assert refused == set(GL43_METHODS)
    assert gl43_skip_reason(Context33(gl)) == "needs OpenGL 4.3 (compute shaders); this context is 3.3"


@pytest.mark.slow
@pytest.mark.parametrize("override,outcomes", [("3.3", {"passed": 2, "skipped": 2}), (None, {"passed": 4})])
def test_gl43_tests_skip_on_a_3_3_context(pytester, monkeypatch, override, outcomes):
    """The suite's conftest in a pytest of its own, on a real 3.3-only context (Mesa's version override)."""
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(test_probe="""
        import pytest

        @pytest.mark.gl43
        def test_needs_compute_shaders(gl):
            assert gl.version_code >= 430

        @pytest.mark.parametrize("method", ["two-pass", "two-pass-compute"])
        def test_per_method(gl, method):
            assert method == "two-pass" or gl.version_code >= 430

        def test_any_context(gl):
            assert gl.version_code >= 330
    """)
    if override is None:
        monkeypatch.delenv("MESA_GL_VERSION_OVERRIDE", raising=False)
    else:
        monkeypatch.setenv("MESA_GL_VERSION_OVERRIDE", override)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider", "-q", "-rs")
    if override is None:
        from caustics.gl import get_context
        if get_context().version_code < 430:
            pytest.skip("this machine's own context is 3.3: nothing to compare")
    result.assert_outcomes(**outcomes)
    if override:
        result.stdout.fnmatch_lines(["*needs OpenGL 4.3 (compute shaders); this context is 3.3*"])


def test_the_test_session_never_touches_the_repository_cache(tmp_path_factory):
    """conftest points CAUSTICS_CACHE into pytest's temporary folder, for this process and its subprocesses."""
    from reference.cache import cache_dir
    base = tmp_path_factory.getbasetemp().resolve()
    repo_cache = Path(__file__).resolve().parent.parent / ".cache" / "references"
    assert cache_dir().resolve().is_relative_to(base) and cache_dir().resolve() != repo_cache
    child = subprocess.run([sys.executable, "-c", "from reference.cache import cache_dir; print(cache_dir())"],
                           capture_output=True, text=True, check=True)
    assert Path(child.stdout.strip()).resolve() == cache_dir().resolve()


def test_the_layers_are_this_checkouts_packages():
    """``caustics``, ``reference`` and ``experiments`` (generic top-level names, README 'Layout') resolve to one
    checkout, so another package of the same name in the environment cannot stand in for one of them."""
    import caustics
    import experiments
    import reference
    roots = {Path(m.__file__).resolve().parent.parent for m in (caustics, reference, experiments)}
    assert roots == {Path(__file__).resolve().parent.parent}, roots
    assert (Path(reference.__file__).parent / "stratified.py").is_file()
    assert (Path(experiments.__file__).parent / "runner.py").is_file()
