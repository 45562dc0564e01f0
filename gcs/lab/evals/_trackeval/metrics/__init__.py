from .clear import CLEAR
from .hota import HOTA
from .identity import Identity
