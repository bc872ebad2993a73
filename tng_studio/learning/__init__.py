"""Learned models of TNG Studio: the frozen shared image encoder and the heads trained on its features."""
