"""Can the instruction encoder ground a program it never trained on, when told what to learn?

The button tasks' instruction names a program ("press orange once, then blue twice"); a policy must read
"the colour of press k" from it at every call. Before any memory question, this asks whether the encoder
can represent that map at all for held-out programs, given *direct* supervision (far more than the action
loss gives it):

- the text path of ``SmallVisionLanguageEncoder`` reads the instruction: hashed words, then ``text_layers``
  layers of its ``text_encoder`` at width ``token_dim`` (``--encoder transformer``: learned positions and
  pre-norm transformer layers; ``gru``: a bidirectional GRU);
- a readout with one learned query per press index k (``--readout attend``: cross-attention to the
  instruction tokens, as the action expert reads its context; ``pooled``: an MLP on the mean token and a
  one-hot of k) predicts the colour of press k, or "done" for k >= the program's length;
- trained with cross-entropy on the training distribution's programs (``envs/ButtonSequence.yaml``: lengths
  1-4 over orange / blue, T1-T3 excluded), every k in 0..4, and tested on T1-T3.

It reports, per variant and seed, the held-out programs' accuracy per press and whole programs right
(all five k). A whole-program accuracy at chance says the encoder cannot hold the map, and no memory or
training recipe change can fix the policy above it; a high one puts the failure in what the policy's
training makes the encoder learn (docs/experiments/held_out_instructions.md).

    python scripts/grounding_probe.py --encoder transformer,gru --seeds 0,1,2,3,4 --text-layers 1,2 --readout attend

An argparse loop, not a Hydra multirun as ``scripts/memory_sweep.py`` is: each grid point takes seconds and
writes no results file (the table is logged row by row), so one job per point adds a folder of rows and
Hydra's start-up per job for nothing the loop lacks.
"""

from __future__ import annotations

import argparse
import itertools
import logging

import torch
from torch import Tensor, nn

from recast_rl.envs.tasks.programs import MAX_PROGRAM_LENGTH, NAMED_PROGRAMS, instruction_text
from recast_rl.model.backbone.small import SmallEncoderConfig, SmallVisionLanguageEncoder

log = logging.getLogger("grounding_probe")

COLOURS = ("orange", "blue")
DONE = len(COLOURS)  # class index of "no press k: the program is finished"
HELD_OUT = ("T1", "T2", "T3")


def all_programs(lengths: tuple[int, ...] = (1, 2, 3, 4)) -> list[tuple[str, ...]]:
    return [p for n in lengths for p in itertools.product(COLOURS, repeat=n)]


def labels(program: tuple[str, ...]) -> list[int]:
    """Class of press k for k = 0 .. MAX_PROGRAM_LENGTH (the last is always "done")."""
    return [COLOURS.index(program[k]) if k < len(program) else DONE for k in range(MAX_PROGRAM_LENGTH + 1)]


class PressReader(nn.Module):
    """Instruction -> logits of the colour of press k, for every k: [B, K, n_colours + 1]."""

    def __init__(self, width: int, text_layers: int, readout: str, encoder: str = "transformer") -> None:
        super().__init__()
        self.encoder = SmallVisionLanguageEncoder(SmallEncoderConfig(
            token_dim=width, cameras=(), text_encoder=encoder, text_layers=text_layers, text_heads=4))
        self.readout = readout
        n_queries = MAX_PROGRAM_LENGTH + 1
        self.queries = nn.Parameter(torch.randn(n_queries, width) * 0.02)  # [K, D]
        if readout == "attend":
            self.attend = nn.MultiheadAttention(width, 4, batch_first=True)
        elif readout != "pooled":
            raise ValueError(f"readout={readout!r} is invalid: expected 'attend' or 'pooled'")
        self.head = nn.Sequential(nn.Linear(width, width), nn.GELU(), nn.Linear(width, len(COLOURS) + 1))

    def forward(self, instructions: list[str]) -> Tensor:
        ids, mask = self.encoder.tokenize(instructions)
        tokens, mask = self.encoder(None, None, None, ids, mask)  # [B, L, D], [B, L]
        queries = self.queries.expand(len(instructions), -1, -1)  # [B, K, D]
        if self.readout == "attend":
            read, _ = self.attend(queries, tokens, tokens, key_padding_mask=~mask)  # [B, K, D]
        else:
            pooled = (tokens * mask[..., None]).sum(1) / mask.sum(1, keepdim=True)  # [B, D]
            read = pooled[:, None] + queries
        return self.head(read + queries)  # [B, K, C]


def run(seed: int, text_layers: int, readout: str, width: int, steps: int, lr: float,
        encoder: str = "transformer") -> dict[str, float]:
    torch.manual_seed(seed)
    held = {NAMED_PROGRAMS[name] for name in HELD_OUT}
    train = [p for p in all_programs() if p not in held]
    test = [NAMED_PROGRAMS[name] for name in HELD_OUT]
    train_text = [instruction_text(p) for p in train]
    train_y = torch.tensor([labels(p) for p in train])  # [N, K]
    model = PressReader(width, text_layers, readout, encoder)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    for _ in range(steps):
        logits = model(train_text)
        loss = nn.functional.cross_entropy(logits.flatten(0, 1), train_y.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        train_right = (model(train_text).argmax(-1) == train_y).all(-1).float().mean().item()
        pred = model([instruction_text(p) for p in test]).argmax(-1)  # [3, K]
        truth = torch.tensor([labels(p) for p in test])
    right = pred == truth
    out = {"train_programs": train_right, "held_out_presses": right.float().mean().item(),
           "held_out_programs": right.all(-1).float().mean().item()}
    for name, row in zip(HELD_OUT, right, strict=True):
        out[name] = bool(row.all())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--text-layers", default="0,1,2")
    parser.add_argument("--readout", default="attend,pooled")
    parser.add_argument("--encoder", default="transformer", help="comma-separated: transformer, gru")
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--lr", type=float, default=3e-3)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(1)
    log.info("| encoder | readout | text layers | seed | train programs right | held-out presses "
             "| held-out programs | T1 | T2 | T3 |")
    log.info("|---|---|---|---|---|---|---|---|---|---|")
    grid = itertools.product(args.encoder.split(","), args.readout.split(","),
                             (int(n) for n in args.text_layers.split(",")), (int(s) for s in args.seeds.split(",")))
    for encoder, readout, layers, seed in grid:
        r = run(seed, layers, readout, args.width, args.steps, args.lr, encoder)
        named = " | ".join("ok" if r[name] else "wrong" for name in HELD_OUT)
        log.info(f"| {encoder} | {readout} | {layers} | {seed} | {r['train_programs']:.2f} "
                 f"| {r['held_out_presses']:.2f} | {r['held_out_programs']:.2f} | {named} |")


if __name__ == "__main__":
    main()
