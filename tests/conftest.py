"""Shared test settings: the CPU kernels are pinned before any test module loads numpy or torch
(configs). The slow marker is registered in pyproject.toml: a plain `pytest` deselects it,
`pytest -m "slow or not slow"` (.ci/run) runs everything."""
import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
