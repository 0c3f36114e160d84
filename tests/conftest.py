import cv2  # noqa: F401  (import before pycolmap, see the pycolmap notes)
