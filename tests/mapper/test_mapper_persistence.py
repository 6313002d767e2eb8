"""Which map a mapper starts from (issue 17): a new run starts empty; a restart inside the
same run restores its snapshot and replays its journal (nothing but at most the frame in
hand lost); a resume must be of the same scenario."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas.keys import OBSERVATIONS, settings_topic
from schemas.messages import ObjectLibrary, SettingsUpdate, SettingValue
from schemas.snapshot import read_header, scenario_identity
from services.bus import FakeBus, FakeHub
from services.mapper.config import MapperSettings
from services.mapper.errors import ResumeError
from services.mapper.journal import journal_path, read_journal
from services.mapper.node import MapperNode
from services.mapper.persistence import load_map, load_snapshot, snapshot_bytes
from tests.mapper.test_mapper_node import observation_message, scene_frame

CORRIDOR = scenario_identity("corridor", {"objects": [1], "events": []})
OTHER = scenario_identity("corridor", {"objects": [2], "events": []})  # same name, edited


class Stack:
    """One mapper node on a fake hub, driven frame by frame (no thread: ``step``)."""

    def __init__(self, settings: MapperSettings, run_id: str) -> None:
        self.hub = FakeHub()
        self.perception = FakeBus("perception", self.hub)
        self.obs = self.perception.publisher(OBSERVATIONS)
        self.upd = self.perception.publisher(settings_topic("mapper"))
        self.cbf = FakeBus("cbf", self.hub)
        self.libraries = self.cbf.library_queue(maxlen=1000)
        self.bus = FakeBus("mapper", self.hub)
        self.node = MapperNode(self.bus, settings, run_id)

    def restore(self) -> None:
        """As ``node.run`` does it: restore, and publish a map restored inside the run."""
        self.node.restore()
        if self.node.restored_own and len(self.node.library):
            self.node.publish(self.node.library.stamp, -1)

    def frame(self, n: int) -> ObjectLibrary:
        self.obs.put(observation_message(scene_frame(n), 0.2 * n, n))
        self.node.step()
        (lib,) = self.libraries.drain()
        return lib

    def update(self, values: dict[str, SettingValue]) -> None:
        self.upd.put(SettingsUpdate(service="mapper", values=values))

    def kill(self) -> None:
        """What a SIGKILL leaves: the files as written so far, no shutdown snapshot."""
        self.node._writer.flush()
        if self.node._journal is not None:
            self.node._journal.flush()

    def stop(self) -> None:
        self.node.shutdown()

    def counter(self, name: str) -> int:
        return self.bus.status.get(name)


def settings_at(tmp_path: Path, **kw: object) -> MapperSettings:
    return MapperSettings.model_validate(
        {"snapshot_path": tmp_path / "snap" / "library.msgpack", "scenario": CORRIDOR, **kw}
    )


def test_a_new_run_starts_empty_and_keeps_the_earlier_runs_map(tmp_path: Path) -> None:
    settings = settings_at(tmp_path)
    first = Stack(settings, "run-a")
    first.restore()
    for n in range(4):
        lib = first.frame(n)
    first.stop()
    assert [o.n_observations for o in lib.objects] == [4, 4]
    header = read_header(settings.snapshot_path)
    assert (header.run_id, header.scenario, header.frame_seq) == ("run-a", CORRIDOR, 3)
    assert (header.stamp, header.frame_count, header.objects) == (0.2 * 3, 4, 2)

    second = Stack(settings, "run-b")  # the same folder, a new run
    second.restore()
    assert second.libraries.drain() == []  # nothing restored to publish
    lib = second.frame(0)
    assert [o.n_observations for o in lib.objects] == [1, 1]  # an empty start
    assert second.counter("snapshot_restored") == 0
    kept = settings.snapshot_path.with_name("library.msgpack.previous")
    assert read_header(kept).run_id == "run-a" and len(load_map(kept).objects) == 2
    second.stop()
    assert read_header(settings.snapshot_path).run_id == "run-b"


def test_a_killed_mapper_comes_back_with_every_frame_it_had_published(tmp_path: Path) -> None:
    """Default snapshot period (50 frames): killed after 7 frames, before any snapshot,
    with a live settings update in between; the journal replayed gives the very library."""
    settings = settings_at(tmp_path)
    assert settings.snapshot_every == 50
    first = Stack(settings, "run-a")
    first.restore()
    for n in range(7):
        if n == 3:
            first.update({"tau": 0.05})
        published = first.frame(n)
    first.kill()
    assert not settings.snapshot_path.exists()  # no snapshot was due yet
    journal = read_journal(journal_path(settings.snapshot_path))
    assert journal is not None and [e.kind for e in journal.entries].count("observation") == 7

    again = Stack(settings, "run-a")  # the supervisor restarts it inside the same run
    again.restore()
    (restored,) = again.libraries.drain()
    assert (restored.frame_seq, restored.stamp) == (-1, published.stamp)
    assert [o.model_dump() for o in restored.objects] == [o.model_dump() for o in published.objects]
    assert again.node.settings.tau == 0.05  # the live update came back too
    assert again.counter("snapshot_restored") == 1 and again.counter("journal_replayed") == 7
    assert snapshot_bytes(again.node.library) == snapshot_bytes(first.node.library)
    # and it goes on as the killed one would have
    assert again.frame(7).model_dump(exclude={"seq", "wall_time"}) == first.frame(7).model_dump(
        exclude={"seq", "wall_time"}
    )


def test_snapshot_then_journal_and_a_torn_last_record(tmp_path: Path) -> None:
    settings = settings_at(tmp_path, snapshot_every=3)
    first = Stack(settings, "run-a")
    first.restore()
    libs = [first.frame(n) for n in range(5)]
    first.kill()
    assert read_header(settings.snapshot_path).frame_count == 3
    journal = read_journal(journal_path(settings.snapshot_path))
    assert journal is not None and [e.seq for e in journal.entries] == [4, 5]  # compacted
    with journal_path(settings.snapshot_path).open("r+b") as fh:  # cut the last record short
        fh.truncate(fh.seek(0, 2) - 100)

    again = Stack(settings, "run-a")
    again.restore()
    (restored,) = again.libraries.drain()
    assert again.counter("journal_torn_tail") == 1 and again.counter("journal_replayed") == 1
    assert restored.stamp == libs[3].stamp  # only the last frame's updates are lost
    assert [o.n_observations for o in restored.objects] == [4, 4]


def test_resume_from_a_map_of_the_same_scenario(tmp_path: Path) -> None:
    settings = settings_at(tmp_path)
    first = Stack(settings, "run-a")
    first.restore()
    for n in range(4):
        first.frame(n)
    first.stop()
    resumed = settings.model_copy(update={"resume_from": settings.snapshot_path})
    second = Stack(resumed, "run-b")
    second.restore()
    assert second.libraries.drain() == []  # first published with the new run's first frame
    assert [
        o.n_observations for o in sorted(second.node.library.objects.values(), key=lambda o: o.id)
    ] == [4, 4]
    assert second.counter("snapshot_resumed") == 1
    assert read_header(settings.snapshot_path).run_id == "run-b"  # written at once
    assert [o.n_observations for o in second.frame(4).objects] == [5, 5]
    second.kill()
    third = Stack(resumed, "run-b")  # restarted inside run b: its own map, not a resume
    third.restore()
    (back,) = third.libraries.drain()
    assert [o.n_observations for o in back.objects] == [5, 5]
    assert third.counter("snapshot_resumed") == 0 and third.counter("snapshot_restored") == 1


def test_resume_from_another_scenario_is_refused_naming_both(tmp_path: Path) -> None:
    settings = settings_at(tmp_path)
    first = Stack(settings, "run-a")
    first.restore()
    first.frame(0)
    first.stop()
    other = settings_at(tmp_path / "b", scenario=OTHER, resume_from=settings.snapshot_path)
    second = Stack(other, "run-b")
    with pytest.raises(ResumeError) as err:
        second.node.restore()
    assert CORRIDOR in str(err.value) and OTHER in str(err.value)
    assert str(settings.snapshot_path) in str(err.value)
    assert len(load_snapshot(settings.snapshot_path.read_bytes())[0]) == 2  # kept


def test_scenario_identity_is_the_world_not_the_file() -> None:
    world = {"objects": [{"name": "drawer", "size": [0.5, 0.5, 0.75]}], "events": []}
    same = {"events": [], "objects": [{"size": [0.5, 0.5, 0.75], "name": "drawer"}]}
    moved = {"objects": [{"name": "drawer", "size": [0.5, 0.5, 0.8]}], "events": []}
    assert scenario_identity("a", world) == scenario_identity("a", same)
    assert scenario_identity("a", world) != scenario_identity("a", moved)
    assert scenario_identity("a", world) != scenario_identity("b", world)
    assert scenario_identity("a", world).startswith("a@sha256:")


def test_a_kill_at_any_byte_of_the_journal_loses_at_most_the_frame_being_written(
    tmp_path: Path,
) -> None:
    """The journal as a kill can leave it: cut at every record boundary and inside every
    record. The restart comes back with the library published for the last whole record,
    whatever came after is at most the one frame being written."""
    settings = settings_at(tmp_path)
    first = Stack(settings, "run-a")
    first.restore()
    published = [first.frame(n) for n in range(5)]
    first.kill()
    jpath = journal_path(settings.snapshot_path)
    whole = jpath.read_bytes()
    # record boundaries: the header, then one record per frame (length-prefixed)
    bounds, pos = [], 0
    while pos < len(whole):
        pos += 8 + int.from_bytes(whole[pos : pos + 4], "little")
        bounds.append(pos)
    assert len(bounds) == 1 + len(published)
    for k in range(len(published) + 1):  # k whole frame records survive
        end = bounds[k]
        cuts = (
            [end]
            if k == len(published)
            else [end, end + 3, (end + bounds[k + 1]) // 2, bounds[k + 1] - 1]
        )
        for cut in cuts:
            jpath.write_bytes(whole[:cut])
            again = Stack(settings, "run-a")
            again.restore()
            got = again.libraries.drain()
            if k == 0:
                assert got == []  # nothing was journalled yet: an empty start
            else:
                (restored,) = got
                assert [o.model_dump() for o in restored.objects] == [
                    o.model_dump() for o in published[k - 1].objects
                ], (k, cut)
            again.kill()
    jpath.write_bytes(whole)
