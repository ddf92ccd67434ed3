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
