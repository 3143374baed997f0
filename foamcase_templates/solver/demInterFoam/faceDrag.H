/*---------------------------------------------------------------------------*\
    gravelfoam: demInterFoam

Description
    Unresolved coupling (faceDrag): the drag on the cell faces and the share of
    each face force that goes to each of its two cells.

    Faces (UEqn.H, pEqn.H).  Between two cell centres P and N the flow crosses
    two half cells in series; in a steady bed the drop over a half cell of
    length d is d R q (q the superficial velocity, R = K/eps^2 the cell's
    resistance: -grad p = K U/eps = R q in model A).  The face's drag
    coefficient is therefore eps_f^2 R_f with R_f = reverseLinear(R) = (d_P R_P
    + d_N R_N)/d, and 1/A_f = 1/(1/interpolate(1/A0) + eps_f^2 R_f), A0 = A - K.
    The flux of HbyA0 = H/A0 and the ddt correction are taken for eps U (the
    superficial velocity a steady flow carries unchanged across a jump in eps),
    so that their time-step parts cancel in a steady flow.  The linear
    interpolation of 1/A and H/A that this replaces mixed a small and a large
    1/A and the clear cell's U with the bed cell's U/eps at a bed face: about
    one bed cell's drop was lost at the two faces, more at large time steps.

    Cells.  The pressure-type face force G (pressure, buoyancy, surface
    tension) splits into the part D = eps_f^2 (R_f phi - reverseLinear(K Us/
    eps^2).Sf), which balances the face drag, and the rest G - D.  The cell's
    half of the face carries the fraction d_P R_P/(d R_f) of D, i.e. the cell
    gets the face's D times

        share_P = R_P/R_f      (1 with equal R; 1 where R_f = 0)

    (the shares of P and N, weighted by d_P and d_N, add up to d), and G - D
    in fvc::reconstruct's equal shares.  A clear cell beside a bed face thus
    gets none of the face's drag drop, the bed cell all of it, and both cell
    velocities come out as the face fluxes say (U_s and U_s/eps).  With equal
    shares the clear cell got half the bed cell's drop: an odd-even cell
    velocity beside each bed face that no drag damps (0 to 2.2 U_s).  Without
    drag (K = 0, D = 0) all of this is resolved mode's discretisation.

    halfCellReconstruct is fvc::reconstruct with these shares: for each cell,
    inv(sum Sf Sf/|Sf|) & sum share (Sf/|Sf|) ssf over its faces.

\*---------------------------------------------------------------------------*/

namespace Foam
{

//- Owner and neighbour shares R_P/R_f of each face (1 where R_f = 0, and on uncoupled
//  boundary patches)
inline void halfCellShares
(
    const volScalarField& resistance,
    const surfaceScalarField& resistancef,
    surfaceScalarField& shareOwn,
    surfaceScalarField& shareNei
)
{
    const fvMesh& mesh = resistance.mesh();
    const labelUList& own = mesh.owner();
    const labelUList& nei = mesh.neighbour();
    const scalarField& r = resistance.primitiveField();

    forAll(own, facei)
    {
        const scalar total = resistancef[facei];
        if (total > VSMALL)
        {
            shareOwn[facei] = r[own[facei]]/total;
            shareNei[facei] = r[nei[facei]]/total;
        }
    }

    forAll(mesh.boundary(), patchi)
    {
        fvsPatchScalarField& pOwn = shareOwn.boundaryFieldRef()[patchi];
        pOwn = 1.0;
        if (mesh.boundary()[patchi].coupled())
        {
            const scalarField rIn
            (
                resistance.boundaryField()[patchi].patchInternalField()
            );
            const fvsPatchScalarField& pr = resistancef.boundaryField()[patchi];
            forAll(pOwn, i)
            {
                if (pr[i] > VSMALL)
                {
                    pOwn[i] = rIn[i]/pr[i];
                }
            }
        }
        shareNei.boundaryFieldRef()[patchi] = pOwn;
    }
}


//- fvc::reconstruct with a share of each face value for its owner and neighbour
inline tmp<volVectorField> halfCellReconstruct
(
    const surfaceScalarField& ssf,
    const surfaceScalarField& shareOwn,
    const surfaceScalarField& shareNei
)
{
    const fvMesh& mesh = ssf.mesh();
    const surfaceVectorField SfHat(mesh.Sf()/mesh.magSf());
    const labelUList& own = mesh.owner();
    const labelUList& nei = mesh.neighbour();

    volVectorField sum
    (
        IOobject("halfCellSum(" + ssf.name() + ')', ssf.instance(), mesh),
        mesh,
        dimensioned<vector>(ssf.dimensions(), Zero),
        extrapolatedCalculatedFvPatchVectorField::typeName
    );
    vectorField& sumI = sum.primitiveFieldRef();

    forAll(own, facei)
    {
        const vector v(SfHat[facei]*ssf[facei]);
        sumI[own[facei]] += shareOwn[facei]*v;
        sumI[nei[facei]] += shareNei[facei]*v;
    }

    forAll(mesh.boundary(), patchi)
    {
        const labelUList& cells = mesh.boundary()[patchi].faceCells();
        const fvsPatchVectorField& pSfHat = SfHat.boundaryField()[patchi];
        const fvsPatchScalarField& pssf = ssf.boundaryField()[patchi];
        const fvsPatchScalarField& pShare = shareOwn.boundaryField()[patchi];
        forAll(cells, i)
        {
            sumI[cells[i]] += pShare[i]*pSfHat[i]*pssf[i];
        }
    }
    sum.correctBoundaryConditions();

    tmp<volVectorField> tres
    (
        new volVectorField
        (
            IOobject
            (
                "halfCellReconstruct(" + ssf.name() + ')',
                ssf.instance(),
                mesh,
                IOobject::NO_READ,
                IOobject::NO_WRITE
            ),
            inv(fvc::surfaceSum(SfHat*mesh.Sf())) & sum,
            extrapolatedCalculatedFvPatchVectorField::typeName
        )
    );
    tres.ref().correctBoundaryConditions();
    return tres;
}


//- The model-A cell force eps grad(...) from the face forces G (pressure-type, eps_f times
//  the face gradients, times |Sf|), of which D balances the face drag: D in the half-cell
//  shares, G - D in fvc::reconstruct's equal shares
inline tmp<volVectorField> faceForceReconstruct
(
    const surfaceScalarField& G,
    const surfaceScalarField& D,
    const surfaceScalarField& epsf,
    const volScalarField& eps,
    const surfaceScalarField& shareOwn,
    const surfaceScalarField& shareNei
)
{
    return
        eps
       *(
            halfCellReconstruct(D/epsf, shareOwn, shareNei)
          + fvc::reconstruct((G - D)/epsf)
        );
}

} // End namespace Foam


// ************************************************************************* //
