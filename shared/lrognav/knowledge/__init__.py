"""Object-to-room (O2R) knowledge: LLM score matrices, how to build them, how they compare to data.

- :mod:`lrognav.knowledge.o2r`: the :class:`O2RMatrix` type, its JSON format, the shipped
  authors' Gibson matrix (:func:`load_authors_gibson`).
- :mod:`lrognav.knowledge.llm`: an OpenAI-compatible chat client over HTTP and a JSONL answer cache.
- :mod:`lrognav.knowledge.prompts`: the positive/negative chain-of-thought prompts and the parser
  of their machine-readable score block.
- :mod:`lrognav.knowledge.build`: asks a model every question of a vocabulary and assembles a matrix.
- :mod:`lrognav.knowledge.stats`: empirical object-room statistics from 3D Scene Graph (Gibson) and
  Matterport3D co-occurrence counts, and rank correlations against an O2R matrix.
- :mod:`lrognav.knowledge.plots`: heatmaps and comparison figures (matplotlib).
"""

from lrognav.knowledge.o2r import O2RFormatError, O2RMatrix, load_authors_gibson

__all__ = ["O2RFormatError", "O2RMatrix", "load_authors_gibson"]
