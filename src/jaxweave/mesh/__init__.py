"""The discrete mesh stage (NumPy): volume meshes of the RVE, fibre frames, periodic constraints."""

from .volume import (
    ALPHA,
    MeshError,
    TetMesh,
    boundary_faces,
    check_mesh,
    quality_summary,
    tet_quality,
    tet_volumes,
    tetrahedralize_box,
)

__all__ = [
    "ALPHA",
    "MeshError",
    "TetMesh",
    "boundary_faces",
    "check_mesh",
    "quality_summary",
    "tet_quality",
    "tet_volumes",
    "tetrahedralize_box",
]
