"""LLM backbones: the Llama-2 family and its tiny CPU variant (``llama2``)."""
