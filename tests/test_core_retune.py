

def test_mpc_retune_of_weights_equals_an_mpc_built_with_them():
    """New weights from the next solve: the same plan as a controller built with them."""
    from tank_mpc.controller import LineMpc
    from tank_mpc.settings import MpcSettings
    params = LineParams(n_tanks=3)
    settings = MpcSettings(horizon_steps=30)
    levels, flows, maxima = [4.1, 3.9, 4.0], [4500.0] * 4, [9000.0, 9000.0, 9000.0, 3500.0]
    retuned = LineMpc(params, settings)
    retuned.step(levels, flows, maxima, 4500.0, [4.0] * 3)
    retuned.retune(level_weight=100.0, move_weight=1.0)
    fresh = LineMpc(params, MpcSettings(horizon_steps=30, level_weight=100.0, move_weight=1.0))
    fresh.restore(retuned.state())   # the same warm start and last good plan
    a = retuned.step(levels, flows, maxima, 4500.0, [4.0] * 3)
    b = fresh.step(levels, flows, maxima, 4500.0, [4.0] * 3)
    assert a.success and b.success
    assert_allclose(a.flows_kg_min, b.flows_kg_min, rtol=0, atol=1e-6,
                    err_msg='retuned MPC does not solve the problem with the new weights')
    untouched = LineMpc(params, settings)
    untouched.restore(fresh.state())
    assert retuned.settings.level_weight == 100.0 and untouched.settings.level_weight == 1000.0


def test_mpc_retune_refuses_what_is_built_in():
    from tank_mpc.controller import LineMpc
    from tank_mpc.settings import MpcSettings
    mpc = LineMpc(LineParams(n_tanks=2), MpcSettings(horizon_steps=10))
    with pytest.raises(ValueError, match='cannot retune'):
        mpc.retune(horizon_steps=20)
    with pytest.raises(ValueError):
        mpc.retune(time_budget_s=-1.0)
    assert mpc.settings.time_budget_s == MpcSettings().time_budget_s
