"""posterior.nc without and with the predictive groups (issue 13: a lighter default file)."""

import numpy as np
import pytest

from cembond_jax.calibration._arviz import PREDICTIVE_GROUPS, az, from_netcdf, to_netcdf


@pytest.fixture(scope="module")
def idata():
    rng = np.random.default_rng(0)  # random arrays standing in for a run's groups
    return az().from_dict(
        posterior={"k": rng.normal(size=(2, 50))},
        log_likelihood={"sigma_obs": rng.normal(size=(2, 50, 30))},
        posterior_predictive={"sigma_obs": rng.normal(size=(2, 50, 30))},
        observed_data={"sigma_obs": rng.normal(size=30)},
        dims={"sigma_obs": ["strength_obs"]},
    )


def test_default_file_leaves_out_the_predictive_groups(idata, tmp_path):
    light, full = tmp_path / "light.nc", tmp_path / "full.nc"
    to_netcdf(idata, light, predictive=False)
    to_netcdf(idata, full)
    got = from_netcdf(light).groups()
    assert "posterior" in got and "observed_data" in got
    assert not set(PREDICTIVE_GROUPS) & set(got)
    back = from_netcdf(full)
    assert set(PREDICTIVE_GROUPS) <= set(back.groups())
    np.testing.assert_array_equal(back.log_likelihood["sigma_obs"].values,
                                  idata.log_likelihood["sigma_obs"].values)
    assert light.stat().st_size < full.stat().st_size


def test_tree_depth_and_its_saturation_count():
    """A NUTS tree at depth d has 2^(d-1) .. 2^d - 1 leapfrog steps; a transition is
    saturated when all max_tree_depth doublings completed, 2^max - 1 steps (Stan's count;
    before 2026-12-25 the test was depth > max, which no transition can pass)."""
    from cembond_jax.calibration._arviz import depth_saturated, tree_depth

    steps = np.array([1, 2, 3, 4, 7, 511, 512, 1022, 1023])
    assert tree_depth(steps).tolist() == [1, 2, 2, 3, 3, 9, 10, 10, 10]
    assert depth_saturated(steps, 10) == 1
    assert depth_saturated(steps, 3) == 5
