"""Test-session settings: MJX compiles slowly on CPU, so reuse compiled programs across runs on this machine."""

from mjx_irl.cli import enable_compilation_cache

enable_compilation_cache()
