"""Shared test settings: the CPU kernels are pinned before any test module loads numpy or torch.
The slow marker is registered in pyproject.toml: a plain `pytest` deselects it,
`pytest -m "slow or not slow"` (.ci/run) runs everything."""
import cpu; cpu.pin()  # noqa: E702  first, before numpy and torch load
