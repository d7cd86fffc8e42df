"""The virtual laboratory tests (method.md stages 3 and 4): biaxial shear and CBR, each a stage
function (config + prepared sample in, series + saved states out), and the Mohr-Coulomb fit of
several biaxial tests."""
