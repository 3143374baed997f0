// demInterFoam: sources of the VoF alpha equation (included by VoF/alphaEqn.H).
//   uncoupled: none (interFoam);
//   coupled (DEM_COUPLED_ALPHA defined): the interstitial flux phi is not solenoidal,
//     div(phi) = -(ddt(eps) + phi & grad(eps))/eps, so the dilatation term alpha*div(phi)
//     is added back: ddt(alpha) + phi & grad(alpha) = 0 (alpha advected, stays bounded).
#ifdef DEM_COUPLED_ALPHA
volScalarField::Internal Sp
(
    IOobject("Sp", runTime.timeName(), mesh),
    mesh,
    dimensionedScalar(dimless/dimTime, Zero)
);
volScalarField::Internal Su
(
    IOobject("Su", runTime.timeName(), mesh),
    mesh,
    dimensionedScalar(dimless/dimTime, Zero)
);
volScalarField::Internal divU(fvc::div(phiCN()));
#else
zeroField Su;
zeroField Sp;
zeroField divU;
#endif
