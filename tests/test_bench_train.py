"""`experiments.bench_train`'s paired timing: a baseline's ratio_vs_K1 comes from chunks
timed in alternation with K1's, the best chunk of each over the same rounds (a fake trainer
with scripted chunk times stands in for the compiled ones; nothing is compiled)."""

from experiments import bench_train


class _FakePrepared:
    """Scripted wall seconds per chunk; records the order in which chunks were timed."""

    log: list = []
    script: dict = {}

    def __init__(self, task, variant, extra=()):
        self.task, self.variant, self.n, self.walls = task, variant, 1, []
        self.cfg = type("Cfg", (), {"n_envs": 10})()
        self._times = iter(self.script[variant])

    def time_chunk(self):
        self.log.append(self.variant)
        self.walls.append(next(self._times))
        return self.walls[-1]

    @property
    def episodes(self):
        return self.n * self.cfg.n_envs

    def result(self):
        return {"s_per_episode": min(self.walls) / self.episodes}


def test_ratio_comes_from_alternated_chunks_of_the_same_rounds(monkeypatch):
    monkeypatch.setattr(bench_train, "_Prepared", _FakePrepared)
    _FakePrepared.log = []
    # K1 was fast in an earlier round (3.0 s), which must not enter this variant's ratio
    _FakePrepared.script = {"K1": [3.0, 5.0, 4.0, 4.5], "mad3pg": [4.4, 3.9, 4.2]}
    peer = _FakePrepared("co_tc", "K1")
    peer.time_chunk()  # an earlier round
    _FakePrepared.log = []
    out = bench_train.bench_against("co_tc", "mad3pg", peer, reps=3)
    assert _FakePrepared.log == ["K1", "mad3pg"] * 3
    assert out["s_per_episode"] == 3.9 / 10
    assert abs(out["ratio_vs_peer"] - 3.9 / 4.0) < 1e-12
