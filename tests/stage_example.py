"""A stage defined outside retrocam, as a user would add one: one module plus one registration.

It numbers each camera's results, checks that they arrive in sequence order,
and notes both in the result's annotations.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from retrocam.result import PairResult


@dataclass(frozen=True)
class CountingOptions:
    fail_on_seq: int | None = field(default=None, metadata={"doc": "raise on this pair"})


class CountingStage:
    name = "counting"

    def __init__(self, options: CountingOptions, camera: str) -> None:
        self.options = options
        self.camera = camera
        self.seen: list[int] = []
        self.out_of_order = 0

    def process(self, result: PairResult) -> PairResult:
        seq = result.pair.seq
        if self.options.fail_on_seq == seq:
            raise RuntimeError("a stage bug")
        if self.seen and seq <= self.seen[-1]:
            self.out_of_order += 1
        self.seen.append(seq)
        notes = {**result.annotations, self.name: {"n": len(self.seen), "camera": self.camera}}
        return replace(result, annotations=notes)

    def counters(self) -> dict[str, int]:
        return {"seen": len(self.seen), "out_of_order": self.out_of_order}
