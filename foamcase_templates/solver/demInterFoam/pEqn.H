// demInterFoam: pressure equation for p_rgh.
//   none:    div(phi) = 0, as interFoam (static mesh)
//   coupled: ddt(eps) + div(eps phi) = 0 with the model-A flux
//            phi = phiHbyA - eps_f/A_f snGrad(p_rgh), i.e. Laplacian coefficient eps_f^2/A_f
//            (unresolved: 1/A_f and the drag of the face series resistance, UEqn.H)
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
    if (faceDrag)
    {
        // phiHbyA of resolved mode with the face 1/A of UEqn.H: the flux of HbyA0 = H/A0
        // and the ddt correction, both written for the superficial velocity eps U (which a
        // steady flow carries unchanged across a jump in eps), times rAU_f/interpolate(1/A0)
        // for the drag.  The ddt correction puts eps0_f phi0 in place of the interpolated
        // eps0 U0 with the coupling coefficient of OpenFOAM's ddtCorr (1 - min(|correction|/
        // |flux|, 1); 0 on patches with a fixed velocity); with a uniform eps and K = 0 all
        // of it is resolved mode's flux(HbyA) + eps_f interpolate(rho rAU) ddtCorr(U, phi).
        const volVectorField HbyA0("HbyA0", trAU0()*UEqn.H());
        const surfaceScalarField phi0
        (
            "phi0", fvc::interpolate(alphac.oldTime())*phi.oldTime()
        );
        const surfaceScalarField phiCorr
        (
            "phiCorr", phi0 - fvc::flux(alphac.oldTime()*U.oldTime())
        );
        surfaceScalarField ddtCoeff
        (
            "ddtCouplingCoeff",
            1.0
          - min
            (
                mag(phiCorr)/(mag(phi0) + dimensionedScalar("small", phi0.dimensions(), SMALL)),
                scalar(1)
            )
        );
        forAll(U.boundaryField(), patchi)
        {
            if
            (
                U.boundaryField()[patchi].fixesValue()
             || isA<cyclicAMIFvPatch>(mesh.boundary()[patchi])
            )
            {
                ddtCoeff.boundaryFieldRef()[patchi] = 0.0;
            }
        }
        tphiHbyA = new surfaceScalarField
        (
            "phiHbyA",
            (
                fvc::flux(alphac*HbyA0)
              + fvc::interpolate(alphac*rho*trAU0())*ddtCoeff*phiCorr/runTime.deltaT()
            )*rAUf/(alphacf*fvc::interpolate(trAU0()))
        );
        // the flux of constrainHbyA's HbyA where U is fixed (inlets, walls)
        surfaceScalarField::Boundary& phiHbyAbf = tphiHbyA.ref().boundaryFieldRef();
        forAll(U.boundaryField(), patchi)
        {
            if
            (
               !U.boundaryField()[patchi].assignable()
             && !isA<fixedFluxExtrapolatedPressureFvPatchScalarField>
                (
                    p_rgh.boundaryField()[patchi]
                )
            )
            {
                phiHbyAbf[patchi] =
                    U.boundaryField()[patchi] & mesh.Sf().boundaryField()[patchi];
            }
        }
    }
    else if (coupled)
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
            if (faceDrag)
            {
                // each cell's momentum balance with the pressure-type face forces (pressure,
                // buoyancy, surface tension; model A: eps times their gradient), the part
                // that balances the face drag in the shares of its half of each face
                // (faceDrag.H), and its own K Us
                const surfaceScalarField flux(p_rghEqn.flux()/alphacf);
                phi = phiHbyA - flux;
                p_rgh.relax();
                U = HbyA
                  + rAU
                   *(
                        faceForceReconstruct
                        (
                            (phig - tphicForces() - flux)/rAUf,
                            tdragf()*phi - tphicForces()/rAUf,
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
