"""Prompt builders: how a conversation becomes the text an LLM backbone sees.

OpenVLA (built on a non-chat Llama-2) uses the bare ``In: ...\\nOut:`` form; Vicuna-based Prismatic models use
the Vicuna v0.1 system prompt. Both produce text only: tokenization, BOS and the action ids are added elsewhere.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


def vla_question(instruction: str) -> str:
    """The question OpenVLA is trained on (SPEC §1); the instruction is lower-cased, as in the release."""
    return f"What action should the robot take to {instruction.lower()}?"


def vla_prompt(instruction: str) -> str:
    """The full inference prompt of the released model card: ``In: <question>\\nOut:``."""
    return PurePromptBuilder().add_turn("human", vla_question(instruction)).get_prompt()


class PromptBuilder(ABC):
    """Accumulates alternating human / gpt turns and renders them as one string."""

    def __init__(self) -> None:
        self.turns: list[tuple[str, str]] = []

    def add_turn(self, role: str, message: str) -> "PromptBuilder":
        expected = "human" if len(self.turns) % 2 == 0 else "gpt"
        if role != expected:
            raise ValueError(f"turn {len(self.turns)} must be from {expected!r}, got {role!r}")
        self.turns.append((role, message.strip() if role == "human" else message))
        return self

    def get_prompt(self) -> str:
        """The rendered conversation; when the last turn is human, it ends with the cue for the model's reply."""
        return self.render(self.turns)

    @abstractmethod
    def render(self, turns: list[tuple[str, str]]) -> str: ...


class PurePromptBuilder(PromptBuilder):
    """``In: {human}\\nOut: {gpt}</s>\\n`` per exchange (Prismatic's ``pure`` builder, used by OpenVLA)."""

    eos = "</s>"

    def render(self, turns: list[tuple[str, str]]) -> str:
        out = ""
        for role, message in turns:
            if role == "human":
                out += f"In: {message}\nOut:"
            else:
                out += f" {message}{self.eos}\n"
        return out


class VicunaV01PromptBuilder(PromptBuilder):
    """Vicuna v0.1: a system prompt, then ``USER: ... ASSISTANT: ...</s>`` exchanges."""

    eos = "</s>"
    system_prompt = (
        "A chat between a curious user and an artificial intelligence assistant. "
        "The assistant gives helpful, detailed, and polite answers to the user's questions."
    )

    def render(self, turns: list[tuple[str, str]]) -> str:
        out = self.system_prompt + " "
        for role, message in turns:
            if role == "human":
                out += f"USER: {message} ASSISTANT:"
            else:
                out += f" {message}{self.eos}"
        return out


PROMPT_BUILDERS: dict[str, type[PromptBuilder]] = {"pure": PurePromptBuilder, "vicuna_v01": VicunaV01PromptBuilder}
