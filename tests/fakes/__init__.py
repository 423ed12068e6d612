"""Tests of the fake LLM servers of :mod:`fakes`, and their pytest fixtures (:mod:`.fixtures`)."""
