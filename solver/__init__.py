"""silmocap.solver: camera and body models and the paper's closed-form pose method. numpy only."""
from .body import Body
from .camera import Camera, Rig
from .errors import InputError, SilmocapError
from .limbs import LimbOptions
from .observations import Observations
from .pose import Poses
from .solve import SolverOptions, solve
from .gating import GatingOptions
from .torso import SequencePrior, TorsoOptions, sequence_prior

__all__ = ["Body", "Camera", "Rig", "InputError", "SilmocapError", "Observations", "Poses",
           "SolverOptions", "LimbOptions", "TorsoOptions", "GatingOptions", "SequencePrior", "sequence_prior", "solve"]
