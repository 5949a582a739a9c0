from click.testing import CliRunner

from frameskip.cli import main


def test_demo_prints_a_summary_per_ratio():
    result = CliRunner().invoke(main, ["demo", "-n", "6", "--ratios", "0.2,1.0"])
    assert result.exit_code == 0, result.output
    assert "6 synthetic trajectories" in result.output
    lines = [line for line in result.output.splitlines() if "│" in line]
    assert any(line.split("│")[1].strip() == "0.2" for line in lines)
    assert any(line.split("│")[1].strip() == "1" for line in lines)


def test_demo_rejects_bad_ratios_and_presets():
    bad = CliRunner().invoke(main, ["demo", "--ratios", "0.2,abc"])
    assert bad.exit_code != 0 and "expected numbers" in bad.output
    bad = CliRunner().invoke(main, ["demo", "--ratios", "1.5"])
    assert bad.exit_code != 0 and "ratio must be in (0, 1]" in str(bad.exception) + bad.output
    bad = CliRunner().invoke(main, ["demo", "--preset", "nope"])
    assert bad.exit_code != 0 and "random" in bad.output
