// demInterFoam: momentum equation.
//   none:    interFoam's   ddt(rho U) + div(rhoPhi U) - div(tau) = sources
//   coupled: ddt(eps rho U) + div(eps rhoPhi U) - eps div(tau) + K U
//                = eps (-grad p_rgh - gh grad rho + f_st) + K Us        (model A)
// with K = Ksl (+ the direct-forcing coefficient in resolved mode); the explicit part K Us
// enters through face fluxes (phicForces) as in MPPICInterFoam.

MRF.correctBoundaryVelocity(U);

tmp<fvVectorMatrix> tUEqn;
tmp<volScalarField> tKimp;
if (coupled)
{
    tKimp = new volScalarField("Kimp", Ksl);
    if (resolved)
    {
        tKimp.ref() += directForcingFactor*alphaSolid*rho/runTime.deltaT();
    }
    tUEqn =
    (
        fvm::ddt(alphacRho, U)
      - fvm::Sp(fvc::ddt(alphacRho) + fvc::div(alphaRhoPhic), U)
      + fvm::div(alphaRhoPhic, U, "div(rhoPhi,U)")
      + alphac()*turbulence->divDevRhoReff(rho, U)
      + fvm::Sp(tKimp(), U)
     ==
        fvOptions(rho, U)
    );
}
else
{
    tUEqn =
    (
        fvm::ddt(rho, U) + fvm::div(rhoPhi, U)
      + MRF.DDt(rho, U)
      + turbulence->divDevRhoReff(rho, U)
     ==
        fvOptions(rho, U)
    );
}
fvVectorMatrix& UEqn = tUEqn.ref();

UEqn.relax();

fvOptions.constrain(UEqn);

// Face flux of the explicit exchange force, scaled by 1/A (zero when uncoupled)
tmp<volScalarField> trAUc;
tmp<surfaceScalarField> trAUcf;
tmp<surfaceScalarField> tphicForces;
if (coupled)
{
    trAUc = 1.0/UEqn.A();
    trAUcf = fvc::interpolate(trAUc());
    tphicForces = fvc::flux(trAUc()*tKimp()*Us);
}

if (pimple.momentumPredictor())
{
    if (coupled)
    {
        solve
        (
            UEqn
         ==
            fvc::reconstruct
            (
                tphicForces()/trAUcf()
              + alphacf*(
                    mixture.surfaceTensionForce()
                  - ghf*fvc::snGrad(rho)
                  - fvc::snGrad(p_rgh)
                )*mesh.magSf()
            )
        );
    }
    else
    {
        solve
        (
            UEqn
         ==
            fvc::reconstruct
            (
                (
                    mixture.surfaceTensionForce()
                  - ghf*fvc::snGrad(rho)
                  - fvc::snGrad(p_rgh)
                )*mesh.magSf()
            )
        );
    }
    fvOptions.correct(U);
}
