"""The paper's evaluation protocol: metrics per range bin, and a model scored on clips with ground truth."""
