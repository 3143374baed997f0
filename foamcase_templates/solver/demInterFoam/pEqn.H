// demInterFoam: pressure equation for p_rgh.
//   none:    div(phi) = 0, as interFoam (static mesh)
//   coupled: ddt(eps) + div(eps phi) = 0 with the model-A flux
//            phi = phiHbyA - eps_f/A_f snGrad(p_rgh), i.e. Laplacian coefficient eps_f^2/A_f
{
    tmp<volScalarField> trAUn;
    tmp<surfaceScalarField> trAUfn;
    if (!coupled)
    {
        trAUn = 1.0/UEqn.A();
        trAUfn = fvc::interpolate(trAUn());
    }
    const volScalarField& rAU = coupled ? trAUc() : trAUn();
    const surfaceScalarField& rAUf = coupled ? trAUcf() : trAUfn();
    volVectorField HbyA(constrainHbyA(rAU*UEqn.H(), U, p_rgh));

    tmp<surfaceScalarField> tphiHbyA;
    if (coupled)
    {
        tphiHbyA = new surfaceScalarField
        (
            "phiHbyA",
            fvc::flux(HbyA) + alphacf*fvc::interpolate(rho*rAU)*fvc::ddtCorr(U, phi)
        );
    }
    else
    {
        tphiHbyA = new surfaceScalarField
        (
            "phiHbyA",
            fvc::flux(HbyA) + MRF.zeroFilter(fvc::interpolate(rho*rAU)*fvc::ddtCorr(U, phi))
        );
    }
    surfaceScalarField& phiHbyA = tphiHbyA.ref();
    MRF.makeRelative(phiHbyA);

    if (p_rgh.needReference())
    {
        adjustPhi(phiHbyA, U, p_rgh);
    }

    surfaceScalarField phig
    (
        (mixture.surfaceTensionForce() - ghf*fvc::snGrad(rho))*rAUf*mesh.magSf()
    );
    if (coupled)
    {
        // model A: pressure, buoyancy and surface tension act on the fluid fraction
        phig = alphacf*phig + tphicForces();
    }

    phiHbyA += phig;

    // fixedFluxPressure: the boundary flux is phiHbyA - eps_f/A_f snGrad(p_rgh) in coupled modes
    if (coupled)
    {
        constrainPressure(p_rgh, U, phiHbyA, surfaceScalarField(alphacf*rAUf), MRF);
    }
    else
    {
        constrainPressure(p_rgh, U, phiHbyA, rAUf, MRF);
    }

    while (pimple.correctNonOrthogonal())
    {
        tmp<fvScalarMatrix> tp_rghEqn;
        if (coupled)
        {
            const surfaceScalarField Dp("Dp", sqr(alphacf)*rAUf);
            tp_rghEqn =
            (
                fvm::laplacian(Dp, p_rgh)
             == fvc::ddt(alphac) + fvc::div(alphacf*phiHbyA)
            );
        }
        else
        {
            tp_rghEqn = (fvm::laplacian(rAUf, p_rgh) == fvc::div(phiHbyA));
        }
        fvScalarMatrix& p_rghEqn = tp_rghEqn.ref();

        p_rghEqn.setReference(pRefCell, getRefCellValue(p_rgh, pRefCell));

        p_rghEqn.solve(mesh.solver(p_rgh.select(pimple.finalInnerIter())));

        if (pimple.finalNonOrthogonalIter())
        {
            if (coupled)
            {
                const surfaceScalarField flux(p_rghEqn.flux()/alphacf);
                phi = phiHbyA - flux;
                p_rgh.relax();
                U = HbyA + rAU*fvc::reconstruct((phig - flux)/rAUf);
            }
            else
            {
                phi = phiHbyA - p_rghEqn.flux();
                p_rgh.relax();
                U = HbyA + rAU*fvc::reconstruct((phig - p_rghEqn.flux())/rAUf);
            }
            U.correctBoundaryConditions();
            fvOptions.correct(U);
        }
    }

    #include "continuityErrs.H"

    p == p_rgh + rho*gh;

    if (p_rgh.needReference())
    {
        p += dimensionedScalar
        (
            "p",
            p.dimensions(),
            pRefValue - getRefCellValue(p, pRefCell)
        );
        p_rgh = p - rho*gh;
    }
}
