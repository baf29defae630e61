"""The study: the paper's figures, baselines, the safety study and the end-to-end demo."""
