import os
import sys

import torch

# Tests import the project's modules from the repo root and the shared mpmath reference.
sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "tests"))
torch.set_num_threads(1)
