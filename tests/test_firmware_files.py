"""The firmware package's own functions (firmware/__init__.py), which need no TensorFlow: they run
without the deploy extra; and agent.write_together, the one atomic write."""
import re

import pytest

import agent
import firmware
import robot


def test_files_are_written_together_or_not_at_all(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    blocked = tmp_path / "sub"
    blocked.write_text("a file where a directory should be")
    with pytest.raises(OSError):
        agent.write_together({str(tmp_path / "a.txt"): "new a", str(blocked / "b.txt"): "new b"})
    assert (tmp_path / "a.txt").read_text() == "old a"        # the first file was not replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "sub"]
    written = agent.write_together(
        {str(tmp_path / "a.txt"): "new a", str(tmp_path / "c.bin"): b"\x01"}
    )
    assert (tmp_path / "a.txt").read_text() == "new a" and len(written) == 2


def test_pairing_secrets_keep_their_keys_and_check_the_mac():
    first = firmware.secrets_file("24:6F:28:AA:BB:CC")
    again = firmware.secrets_file("24:6F:28:AA:BB:CD", existing=first)
    keys = lambda text: re.findall(r"#define ROCK_ESPNOW_\w+ (\{[^}]*\})", text)       # noqa: E731
    assert keys(first) == keys(again) and len(keys(first)) == 2
    assert keys(first) != keys(firmware.secrets_file("24:6F:28:AA:BB:CC"))      # fresh: new keys
    assert "{0x24, 0x6F, 0x28, 0xAA, 0xBB, 0xCD}" in again
    with pytest.raises(ValueError, match="robot_mac"):
        firmware.secrets_file("24:6F:28")


def test_the_simulators_firmware_delay_is_the_budgets_on_the_physics_grid():
    # RockParams.action_delay_s: projection mode's 3.53 ms by the budget, on the 3 ms grid.
    grid = robot.RockParams().physics_dt_s
    assert robot.RockParams().action_delay_s == grid * round(firmware.firmware_delay_s() / grid)


def test_the_build_script_parses_and_pins_the_versions_the_readme_names():
    import os
    import shutil
    import subprocess
    folder = os.path.dirname(firmware.__file__)
    script = os.path.join(folder, "build.sh")
    if shutil.which("bash"):
        subprocess.run(["bash", "-n", script], check=True)              # it parses
    text = open(script).read()
    readme = " ".join(open(os.path.join(folder, "README.md")).read().split())  # lines joined
    assert 'CORE="esp32:esp32@3.3.5"' in text and "`esp32:esp32@3.3.5`" in readme
    for name, version in re.findall(r'"([A-Za-z ]+)@([0-9.]+)"', text):
        assert f"{name}** {version}" in readme or f"{name} {version}" in readme, name
