"""Graph tab → Graph proposals in a real browser: two office trajectories taught in one session
(``record --continuous``), *Propose graph* runs the proposer as a job from the page, and the
operator reviews its proposals there: moves one's mark and accepts it (an edge with snapshots taken
before the new mark), rejects the other; the diagram draws them accordingly."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from studio_page import StudioPage, open_page, running_studio, wait_for

from tng_studio.navigation.propose import load_proposals
from tng_studio.store import ProjectStore
from tng_studio.studio import Studio


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory, office_session: Path) -> Iterator[Studio]:
    root = tmp_path_factory.mktemp("studio-propose") / "meet"
    shutil.copytree(office_session, root)
    with running_studio(root) as s:
        yield s


@pytest.fixture(scope="module")
def ui(chromium, studio: Studio) -> Iterator[StudioPage]:  # type: ignore[no-untyped-def]
    with open_page(chromium, studio) as page:
        yield page


def test_propose_the_graph_then_move_accept_and_reject_proposals_in_the_page(ui: StudioPage, studio: Studio) -> None:
    ui.tab("Graph")
    ui.page.get_by_text("Graph proposals", exact=True).first.click()  # open the folder
    status = ui.page.locator("#tng-proposals-status")
    status.filter(has_text="no proposals yet").wait_for()
    ui.click("Propose graph")
    ui.notification("Propose graph")
    status.filter(has_text="to review").wait_for(timeout=180_000)  # the job ran and its proposals were loaded
    got = studio.loop.call(lambda s: load_proposals(s.store))
    assert got is not None and {(p.src, p.dst) for p in got.proposals} == {("T1", "T4"), ("T4", "T1")}
    assert all(p.mapped and p.status == "proposed" and p.snapshot_frames for p in got.proposals)
    ui.page.locator("#tng-graph-svg path.edge.proposed").nth(1).wait_for()  # both drawn dotted

    first = next(p for p in got.proposals if (p.src, p.dst) == ("T1", "T4"))
    ui.choose("Proposal", f"#{first.id} T1 → T4 · {first.confidence:.2f} ?")
    ui.page.locator("#tng-proposal-info", has_text="T1 → T4").wait_for()
    assert ui.page.locator("#tng-proposal-info img").count() >= 1  # its snapshots, shown
    moved = round(first.at_m - 1.0, 1)
    ui.fill("Leave source at (m)", f"{moved}")
    ui.click("Accept proposal")
    ui.notification("Proposal accepted")
    ids = studio.loop.call(lambda s: {t.id: t.name for t in s.store.trajectories()})
    edges = studio.loop.call(lambda s: s.store.edges())
    assert [(ids[e.src], ids[e.dst]) for e in edges] == [("T1", "T4")]
    snaps = studio.loop.call(lambda s: s.store.snapshots(kind="intersection", edge=("T1", "T4")))
    assert snaps and all(s.marked_by == "proposed" for s in snaps)
    frames = studio.loop.call(lambda s: [s.store.frame(i.frame_id) for snap in snaps for i in snap.images if i.frame_id])
    assert frames and max(f.odom_distance for f in frames) <= moved + 1e-6  # taken again before the moved mark
    ui.page.locator("#tng-graph-svg path.edge:not(.proposed)[data-src='T1'][data-dst='T4']").wait_for()

    other = next(p for p in got.proposals if (p.src, p.dst) == ("T4", "T1"))
    ui.choose("Proposal", f"#{other.id} T4 → T1 · {other.confidence:.2f} ?")
    ui.click("Reject proposal")
    ui.notification("Proposal rejected")
    status.filter(has_text="0 to review").wait_for()
    ui.page.locator("#tng-graph-svg path.edge.proposed").first.wait_for(state="detached")
    saved = studio.loop.call(lambda s: load_proposals(s.store))
    assert saved is not None and sorted(p.status for p in saved.proposals) == ["accepted", "rejected"]
    wait_for(lambda: len(studio.loop.call(lambda s: s.store.edges())) == 1, 5, "one edge")
    ui.screenshot("14-graph-proposals")
    with ProjectStore.open(studio.store.root) as store:  # what was decided is on disk
        assert len(store.edges()) == 1
