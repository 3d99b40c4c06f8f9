"""Released import path (``prismatic.models.backbones.llm.prompting``); the prompt builders live in
:mod:`prismatic.vla.prompting`, beside the action tokens they frame."""

from prismatic.vla.prompting import (
    PROMPT_BUILDERS,
    PromptBuilder,
    PurePromptBuilder,
    VicunaV01PromptBuilder,
    vla_prompt,
    vla_question,
)

__all__ = ["PROMPT_BUILDERS", "PromptBuilder", "PurePromptBuilder", "VicunaV01PromptBuilder", "vla_prompt",
           "vla_question"]
