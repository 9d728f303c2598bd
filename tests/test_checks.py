"""The a-posteriori checks (checks.py) as ``casadi-hbm`` runs them: the HBM against the time
integration (verify) and the truncation check of a frequency response (frf --check)."""


def test_cli_verify_quick_json(capsys):
    """The reduced verification: Nh = 7 is visibly off at the 1100 N peak, Nh = 33 within 1 %
    (512 steps/period leave ~0.4 % time-discretisation error in the reference)."""
    import json as _json
    from casadi_hbm.cli import main
    assert main(["verify", "--quick", "--json"]) == 0
    out = _json.loads(capsys.readouterr().out)
    assert set(out) >= {"max_rel_err", "cases", "wall_s"}
    for c in out["cases"]:
        assert set(c) >= {"n0", "a0", "freq_hz", "hbm_amp_m", "time_amp_m", "rel_err"}
    assert out["max_rel_err_by_nh"]["7"] > 0.015
    assert out["max_rel_err_by_nh"]["33"] < 0.01


def test_cli_frf_truncation_check(capsys):
    import json as _json
    from casadi_hbm.cli import main
    assert main(["frf", "--nh", "3", "--nt", "64", "--check", "--json"]) == 0
    out = _json.loads(capsys.readouterr().out)
    assert out["check_nh"] == 33 and out["check_converged"]
    assert abs(out["truncation_rel_err"]) > 1e-3
