"""Every long command says so before it compiles (`solve.compiled.compiling`, passed down as
`announce`): sweep and montecarlo through `studies.cluster.chunk_results`, fit, monitor, size
and simulate from the CLI. The batch is faked here: the order of the calls is what is checked."""

import dataclasses

from jaxacc.studies import cluster


@dataclasses.dataclass(frozen=True)
class _Job:
    chunk: int = 2
    log: list = dataclasses.field(default_factory=list)

    def batch(self):
        return self

    def chunks(self, rows, start=0):
        for lo in range(start, len(rows), self.chunk):
            self.log.append(f"chunk {lo}")  # the first one compiles
            yield lo, min(lo + self.chunk, len(rows)), {}


def test_announced_once_before_the_first_chunk():
    job = _Job()
    said = []
    announce = lambda m: job.log.append(m) or said.append(m)  # noqa: E731
    out = list(cluster.chunk_results(job, list(range(5)), announce=announce, desc="sweep"))
    assert [lo for lo, _, _ in out] == [0, 2, 4]
    assert len(said) == 1 and said[0].startswith("compiling the batched solve (sweep)")
    assert "minutes" in said[0]
    assert job.log[0] == said[0] and job.log[1] == "chunk 0"


def test_nothing_announced_when_nothing_is_left_to_run():
    said = []
    assert list(cluster.chunk_results(_Job(), [0, 1], start=2, announce=said.append)) == []
    assert said == []
