"""The tests keep a clumped sample's bond law (clumps.kind = bonded): contact.* does not
describe bonds, and a test material built from it alone left the bonds carrying nothing."""

from __future__ import annotations

import xarray as xr
from lab_helpers import sets

from gcrflow import cli
from gcrflow.config import load_config
from gcrflow.engine.state import Material
from gcrflow.lab import loading

BONDS = {"bond_kn": 2.0e8, "bond_ks": 7.0e7, "bond_tensile_strength": 321.0,
         "bond_shear_strength": 123.0}


def test_test_material_keeps_the_samples_bond_law():
    config = load_config(overrides=["contact.friction=0.4"])
    material = loading.test_material(config, sample=Material(kn=1.0, ks=1.0, friction=0.1, **BONDS))
    assert material.friction == 0.4
    assert {key: getattr(material, key) for key in loading.BOND_LAW} == BONDS
    assert loading.test_material(config).bond_kn == 0.0  # no sample: no bonds


def _with_bond_law(path, tmp_path):
    ds = xr.load_dataset(path)
    ds.attrs.update(BONDS)
    out = tmp_path / "bonded_sample.nc"
    ds.to_netcdf(out)
    return str(out)


def test_biaxial_and_cbr_states_carry_the_bond_law(biaxial_sample, cbr_sample, tmp_path):
    out = tmp_path / "biaxial.nc"
    assert cli.main(["-q", "biaxial", _with_bond_law(biaxial_sample, tmp_path), "--out",
                     str(out), *sets(["biaxial.max_strain=0.002"])]) == 0
    state = xr.open_dataset(tmp_path / "biaxial_state_end.nc")
    assert {key: state.attrs[key] for key in loading.BOND_LAW} == BONDS
    out = tmp_path / "cbr.nc"
    assert cli.main(["-q", "cbr", _with_bond_law(cbr_sample, tmp_path), "--out", str(out),
                     *sets(["cbr.piston_width=0.02", "cbr.max_penetration=0.0005",
                            "cbr.save_states=[end]"])]) == 0
    state = xr.open_dataset(tmp_path / "cbr_state_end.nc")
    assert {key: state.attrs[key] for key in loading.BOND_LAW} == BONDS
