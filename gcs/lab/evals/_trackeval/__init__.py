"""TrackEval's CLEAR, Identity and HOTA metrics, vendored from TrackEval 1.3.0 (MIT, LICENSE here;
https://github.com/JonathonLuiten/TrackEval).

The PyPI package pins opencv-python and pulls pycocotools, pillow and tabulate for dataset loaders
and plots we never use, and its opencv-python would shadow our OpenCV build. The metric code is copied
unchanged (metrics/, _timing.py); utils.py keeps only the two names those metrics import. This
package is what `gcs eval track` scores with."""

__version__ = "1.3.0"

from . import metrics, utils
