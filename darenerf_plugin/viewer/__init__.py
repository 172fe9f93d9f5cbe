"""The live web viewer (viser): the scene box, the training and test cameras, the render from the browser's camera
(progressive, sized to the measured render speed), time and output controls, training status and camera paths.

viser is an optional dependency (``pip install 'darenerf[viewer]'``); only :mod:`.server` imports it.
"""
