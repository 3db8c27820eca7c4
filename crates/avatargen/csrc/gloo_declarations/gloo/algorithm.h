// Stand-in for Gloo's header of this name (see ../README.md): c10d's
// ProcessGroupGloo.hpp includes it but needs nothing from it.
#pragma once
