// demInterFoam: force density on the solid, -grad(p) + div(tau)  [N/m^3]
{
    const volScalarField muEff("muEff", rho*turbulence->nuEff());
    const volTensorField gradU(fvc::grad(U));
    forceDensity =
        -fvc::grad(p)
      + fvc::laplacian(muEff, U)
      + fvc::div(fvc::interpolate(muEff*dev2(T(gradU))) & mesh.Sf());
    forceDensity.correctBoundaryConditions();
}
