// demInterFoam: momentum equation.
//   none:    interFoam's   ddt(rho U) + div(rhoPhi U) - div(tau) = sources
//   coupled: ddt(eps rho U) + div(eps rhoPhi U) - eps div(tau) + K U
//                = eps (-grad p_rgh - gh grad rho + f_st) + K Us        (model A)
// with K = Ksl; its explicit part K Us enters through face fluxes (phicForces) as in
// MPPICInterFoam.  Resolved mode adds the direct forcing K_df (Us - U):
//   fraction (default): K_df = A0 min(alphaSolid/(1 - alphaSolid), forcingRatioMax), A0 the
//     momentum diagonal without it, implicit in the diagonal and explicit K_df Us as a cell
//     source, so that a cell's velocity becomes (1 - alphaSolid) U* + alphaSolid Us (U* the
//     unforced prediction): the volume-fraction weighting of fictitious-domain methods
//     (Shirgaonkar, MacIver & Patankar 2009, J. Comput. Phys. 228:2366; Hager 2014, PhD
//     thesis JKU Linz).  Full cells follow Us to 1/(1 + forcingRatioMax), partial cells in
//     proportion to their solid volume, whatever the viscous and time-step coefficients;
//   penalty: K_df = directForcingFactor alphaSolid rho/dt added to K (face fluxes).

MRF.correctBoundaryVelocity(U);

tmp<fvVectorMatrix> tUEqn;
tmp<volScalarField> tKimp;
if (coupled)
{
    tKimp = new volScalarField("Kimp", Ksl);
    if (resolved && !fractionForcing)
    {
        Kdf = directForcingFactor*alphaSolid*rho/runTime.deltaT();
        KdfPerSolid = directForcingFactor*rho/runTime.deltaT();
        tKimp.ref() += Kdf;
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

if (fractionForcing)
{
    const scalarField A0(UEqn.A()().primitiveField());
    const scalarField& as = alphaSolid.primitiveField();
    scalarField& kdf = Kdf.primitiveFieldRef();
    scalarField& kps = KdfPerSolid.primitiveFieldRef();
    forAll(kdf, celli)
    {
        const scalar a = min(max(as[celli], scalar(0)), scalar(1));
        // K_df/alphaSolid = A0/(1 - a), capped where K_df reaches its cap
        const scalar perSolid =
            A0[celli]*min(1/max(1 - a, VSMALL), forcingRatioMax/max(a, VSMALL));
        kps[celli] = a > 0 ? perSolid : A0[celli];
        kdf[celli] = a*perSolid;
    }
    Kdf.correctBoundaryConditions();
    KdfPerSolid.correctBoundaryConditions();
    UEqn += fvm::Sp(Kdf, U);
    UEqn -= Kdf*Us;
}

fvOptions.constrain(UEqn);

// Face coefficients of the pressure equation and the face flux of the explicit exchange
// force K Us scaled by the face 1/A (zero when uncoupled).
//   resolved: rAU_f = interpolate(1/A), the force flux flux(K Us/A) (eps = 1 there);
//   unresolved (faceDrag, see faceDrag.H): the drag enters the faces as the series
//     resistance of the two half cells, rAU_f = 1/(1/interpolate(1/A0) + eps_f^2 R_f) with
//     A0 = A - K the diagonal without the drag, R = K/eps^2 and R_f = reverseLinear(R), and
//     the force flux is eps_f^2 reverseLinear(K Us/eps^2) rAU_f; the cells take the face
//     force that balances the drag in the shares of their half cells (faceDrag.H).
//     Without drag (K = 0) every one of these is the resolved-mode expression.
tmp<volScalarField> trAUc;
tmp<volScalarField> trAU0;
tmp<surfaceScalarField> trAUcf;
tmp<surfaceScalarField> tphicForces;
tmp<surfaceScalarField> tdragf;
tmp<surfaceScalarField> tshareOwn;
tmp<surfaceScalarField> tshareNei;
if (coupled)
{
    const volScalarField AU(UEqn.A());
    trAUc = 1.0/AU;
    if (faceDrag)
    {
        trAU0 = 1.0/(AU - tKimp());
        const surfaceScalarField rAU0f(fvc::interpolate(trAU0()));
        const surfaceScalarField eps2f(sqr(alphacf));
        const volScalarField resistance("resistance", tKimp()/sqr(alphac));
        const surfaceScalarField resistancef
        (
            reverseLinear<scalar>(mesh).interpolate(resistance)
        );
        trAUcf = rAU0f/(1.0 + eps2f*resistancef*rAU0f);
        tphicForces =
            eps2f
           *(reverseLinear<vector>(mesh).interpolate(tKimp()*Us/sqr(alphac)) & mesh.Sf())
           *trAUcf();

        tdragf = new surfaceScalarField("dragf", eps2f*resistancef);
        tshareOwn = new surfaceScalarField
        (
            IOobject("shareOwn", runTime.timeName(), mesh),
            mesh,
            dimensionedScalar("one", dimless, 1.0)
        );
        tshareNei = new surfaceScalarField
        (
            IOobject("shareNei", runTime.timeName(), mesh),
            mesh,
            dimensionedScalar("one", dimless, 1.0)
        );
        halfCellShares(resistance, resistancef, tshareOwn.ref(), tshareNei.ref());
    }
    else
    {
        trAUcf = fvc::interpolate(trAUc());
        tphicForces = fvc::flux(trAUc()*tKimp()*Us);
    }
}

if (pimple.momentumPredictor())
{
    if (faceDrag)
    {
        solve
        (
            UEqn
         ==
            faceForceReconstruct
            (
                alphacf*(
                    mixture.surfaceTensionForce()
                  - ghf*fvc::snGrad(rho)
                  - fvc::snGrad(p_rgh)
                )*mesh.magSf(),
                tdragf()*phi - tphicForces()/trAUcf(),
                alphacf,
                alphac,
                tshareOwn(),
                tshareNei()
            )
          + tKimp()*Us
        );
    }
    else if (coupled)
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
