"""Face-localisation (BlazeFace short range) and landmark (FaceMesh) networks in torch, their weights and
pre/post-processing. Imports torch, numpy and cv2 only; never dms, control or bridge."""
