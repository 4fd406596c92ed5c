"""Active terms, dimensionless groups and the advised model of the packaged scenes."""

import pytest

from femgran import scenes
from femgran.cli import main
from femgran.model import active_terms, advise, groups


def active(scene):
    return {t.label.split(" (")[0] for t in active_terms(scene) if t.active}


def test_a_dry_scene_switches_on_no_fluid_term():
    s = scenes.get("set1", ["physics.fluid=none", "physics.collisions=false"])
    assert active(s) == {"gravity", "packing pressure", "Coulomb friction"}
    dry = scenes.get("unstructured-set1")
    assert dry.fluid is None and advise(dry).fluid == "none"
    assert "no [fluid]" in advise(dry).reasons[-1]


def test_fluid_terms_follow_the_switch():
    s = scenes.get("set4", ["physics.fluid=buoyancy"])
    assert "buoyancy" in active(s) and "drag" not in active(s)
    s = scenes.get("set6")
    assert {"buoyancy", "drag", "k–ε turbulence", "fluid momentum and viscous stress"} <= active(s)
    assert "kinetic sieving" in active(scenes.get("A1.4"))
    split = scenes.get("set1", ["initial.split_fraction=0.5"])
    assert "solid–solid interaction" in active(split)


def test_groups_of_table_31():
    """Archimedes numbers of thesis eq. 4.5 for the sets of table 3.1, by hand."""
    g = 9.81
    for name, rho, nu, d in (("set1", 1.2, 1.7e-5, 3e-3), ("set6", 1000.0, 1e-6, 2e-4)):
        gr = groups(scenes.get(name))
        ar = (2500 - rho) * g * d**3 / (rho * nu**2)
        assert gr["species"][0]["Ar"] == pytest.approx(ar, rel=1e-12)
        assert gr["De"] == pytest.approx(rho / 2500)
    assert groups(scenes.get("set1"))["h_e_over_h0_fit"] == pytest.approx(0.4)


@pytest.mark.parametrize("name, fluid", [("set1", "none"), ("set2", "laminar"),
                                         ("set3", "k-epsilon"), ("set4", "laminar"),
                                         ("set6", "k-epsilon")])
def test_advice_follows_the_thesis_findings(name, fluid):
    assert advise(scenes.get(name)).fluid == fluid


def test_sloped_scenes_are_advised_the_tensor_form():
    assert advise(scenes.get("sloped-set1", ["physics.coulomb=thesis"])).coulomb == "tensor"


def test_advise_command(capsys):
    assert main(["advise", "set3"]) == 0
    out = capsys.readouterr().out
    assert "St_flow" in out and "--set physics.fluid=k-epsilon" in out and "figure 5.8" in out
