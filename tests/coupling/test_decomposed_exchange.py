"""The DEM side of a decomposed case's exchange (:mod:`coupling.foam.decomposed_exchange`),
against Python stand-ins of the ranks (no OpenFOAM): 10 cells split over 3 ranks in a
shuffled order, as decomposePar's ``cellProcAddressing`` may give them.

* a message sent is split by rank: each rank reads exactly its own cells' values, in its
  local order, with the same header values;
* what the ranks send is assembled into the undecomposed order;
* ranks that disagree on a step's time are an ExchangeFormatError naming the rank;
* an absolute exchange folder (one folder for every rank) is refused.
"""

from __future__ import annotations

import numpy as np
import pytest

from coupling.foam.decomposed_exchange import DecomposedEndpoints
from coupling.foam.errors import ExchangeFormatError
from coupling.foam.exchange import fluid_endpoints

N_CELLS = 10


def _label_list(values) -> str:
    head = (
        "FoamFile\n{\n    version 2.0;\n    format ascii;\n    class labelList;\n"
        "    object cellProcAddressing;\n}\n"
    )
    return head + f"{len(values)}\n(\n" + "\n".join(map(str, values)) + "\n)\n"


@pytest.fixture
def case(tmp_path):
    """A case folder with three processor folders; returns (case, addressing)."""
    order = np.random.default_rng(5).permutation(N_CELLS)
    addressing = [order[:4], order[4:7], order[7:]]
    for r, addr in enumerate(addressing):
        mesh = tmp_path / f"processor{r}" / "constant" / "polyMesh"
        mesh.mkdir(parents=True)
        (mesh / "cellProcAddressing").write_text(_label_list(addr.tolist()))
    return tmp_path, addressing


def _ranks(case_dir, addressing):
    return [
        fluid_endpoints(case_dir / f"processor{r}" / "exchange", int(a.size))
        for r, a in enumerate(addressing)
    ]


def test_a_message_sent_is_split_by_rank_in_local_order(case):
    case_dir, addressing = case
    dem = DecomposedEndpoints(case_dir, "exchange")
    assert dem.n_procs == 3 and dem.outgoing.n_cells == N_CELLS
    ranks = _ranks(case_dir, addressing)
    alpha = np.linspace(0.0, 0.45, N_CELLS)
    us = np.arange(3 * N_CELLS, dtype=float).reshape(N_CELLS, 3)
    ksl = 100.0 + np.arange(N_CELLS)
    dem.outgoing.write_step(
        4, 0.04, {"alphaSolid": alpha, "Us": us, "Ksl": ksl}, end_time=0.05, write=True
    )
    for r, ends in enumerate(ranks):
        header, fields = ends.incoming.read_step(4, 1.0)
        assert (header.step, header.time, header.end_time, header.write) == (4, 0.04, 0.05, True)
        assert header.n_cells == addressing[r].size
        np.testing.assert_array_equal(fields["alphaSolid"], alpha[addressing[r]])
        np.testing.assert_array_equal(fields["Us"], us[addressing[r]])
        np.testing.assert_array_equal(fields["Ksl"], ksl[addressing[r]])
    dem.outgoing.wait_taken(4, 1.0)  # every rank's receipt is there


def test_what_the_ranks_send_is_assembled_in_undecomposed_order(case):
    case_dir, addressing = case
    dem = DecomposedEndpoints(case_dir, "exchange")
    ranks = _ranks(case_dir, addressing)
    u = np.random.default_rng(1).normal(size=(N_CELLS, 3))
    p = np.random.default_rng(2).normal(size=N_CELLS)
    for r, ends in enumerate(ranks):
        a = addressing[r]
        ends.outgoing.write_step(
            7,
            0.07,
            {"U": u[a], "p": p[a], "gradp": 2.0 * u[a], "alpha.water": np.ones(a.size)},
        )
    header, fields = dem.incoming.read_step(7, 1.0)
    assert header.n_cells == N_CELLS and header.fields["U"] == [N_CELLS, 3]
    np.testing.assert_array_equal(fields["U"], u)
    np.testing.assert_array_equal(fields["p"], p)
    np.testing.assert_array_equal(fields["gradp"], 2.0 * u)
    assert dem.incoming.pending_steps() == []  # every header taken


def test_ranks_that_disagree_on_the_time_are_refused(case):
    case_dir, addressing = case
    dem = DecomposedEndpoints(case_dir, "exchange")
    for r, ends in enumerate(_ranks(case_dir, addressing)):
        n = addressing[r].size
        zero3, zero = np.zeros((n, 3)), np.zeros(n)
        ends.outgoing.write_step(
            2,
            0.02 if r != 2 else 0.021,
            {"U": zero3, "p": zero, "gradp": zero3, "alpha.water": zero},
        )
    with pytest.raises(ExchangeFormatError, match="processor2 sent time 0.021"):
        dem.incoming.read_step(2, 1.0)


def test_an_absolute_exchange_folder_is_refused(case, tmp_path):
    case_dir, _ = case
    with pytest.raises(ValueError, match="absolute"):
        DecomposedEndpoints(case_dir, tmp_path / "shared_exchange")
