"""Genomes that the preview tests share."""

#: Objects on the bundled image at every grid point (nearly), sized by its brightness, turned
#: along x·y: at n = 128–256 most are below a pixel in a small preview, several in a large one.
DOTS = {
    "type": "image",
    "rotation": "*(x, y)",
    "size": "+(0.3, *(0.7, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}
