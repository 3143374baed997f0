// demInterFoam: constant/couplingProperties and the coupling fields.
//
//   mode         none | static | exchange;   // default none
//   exchangeDir  "exchange";                 // relative to the case, or absolute
//   exchangeTimeout 600;                     // s, wait for a DEM message
//   epsMin       0.2;                        // floor of eps = 1 - alphaSolid
//   resolved     off;                        // direct forcing inside the solid
//   resolvedForcing fraction;                // fraction | penalty (resolved on only)
//   forcingRatioMax 1000;                    // fraction: K_df <= ratio*A0 (full cells)
//   directForcingFactor 10;                  // penalty: K_df = factor*alphaSolid*rho/dt
//   freeSurface  on;                         // off: single phase water, alpha = 1

IOdictionary couplingProperties
(
    IOobject
    (
        "couplingProperties",
        runTime.constant(),
        mesh,
        IOobject::READ_IF_PRESENT,
        IOobject::NO_WRITE
    )
);

const word couplingMode(couplingProperties.lookupOrDefault<word>("mode", "none"));
if (couplingMode != "none" && couplingMode != "static" && couplingMode != "exchange")
{
    FatalIOErrorInFunction(couplingProperties)
        << "mode " << couplingMode << " unknown; expected none, static or exchange"
        << exit(FatalIOError);
}
const bool coupled = (couplingMode != "none");
const bool exchangeMode = (couplingMode == "exchange");
const bool resolved = couplingProperties.lookupOrDefault<Switch>("resolved", false);
const bool freeSurface = couplingProperties.lookupOrDefault<Switch>("freeSurface", true);
const scalar epsMin = couplingProperties.lookupOrDefault<scalar>("epsMin", 0.2);
const scalar directForcingFactor =
    couplingProperties.lookupOrDefault<scalar>("directForcingFactor", 10);
const word resolvedForcing
(
    couplingProperties.lookupOrDefault<word>("resolvedForcing", "fraction")
);
if (resolvedForcing != "fraction" && resolvedForcing != "penalty")
{
    FatalIOErrorInFunction(couplingProperties)
        << "resolvedForcing " << resolvedForcing << " unknown; expected fraction or penalty"
        << exit(FatalIOError);
}
const bool fractionForcing = resolved && resolvedForcing == "fraction";
// Unresolved coupling: face momentum balance with the bed's series resistance on the faces
// (UEqn.H, pEqn.H); its ddt correction is written for the Euler scheme
const bool faceDrag = coupled && !resolved;
if (faceDrag)
{
    const word ddtName("ddt(alphacRho,U)");
    const word scheme(mesh.ddtScheme(ddtName));
    if (scheme != fv::EulerDdtScheme<vector>::typeName)
    {
        FatalErrorInFunction
            << "unresolved coupling needs the Euler scheme for " << ddtName << ", not "
            << scheme << exit(FatalError);
    }
}
const scalar forcingRatioMax =
    couplingProperties.lookupOrDefault<scalar>("forcingRatioMax", 1000);
const scalar exchangeTimeout =
    couplingProperties.lookupOrDefault<scalar>("exchangeTimeout", 600);
fileName exchangeDir(couplingProperties.lookupOrDefault<fileName>("exchangeDir", "exchange"));
exchangeDir.expand();
if (!exchangeDir.isAbsolute())
{
    exchangeDir = runTime.path()/exchangeDir;
}
else if (exchangeMode && Pstream::parRun())
{
    FatalIOErrorInFunction(couplingProperties)
        << "exchangeDir " << exchangeDir << " is absolute: one folder for every rank; in "
        << "parallel give it relative to the case (rank N: processorN/<exchangeDir>)"
        << exit(FatalIOError);
}

if (resolved && !coupled)
{
    FatalIOErrorInFunction(couplingProperties)
        << "resolved on needs mode static or exchange" << exit(FatalIOError);
}
// In parallel each rank exchanges the fields of its own cells: exchangeDir is relative to
// runTime.path(), which is processor<N> of the case (the DEM splits and assembles the
// messages by cellProcAddressing)

Info<< "Coupling: mode " << couplingMode << ", resolved " << resolved;
if (resolved)
{
    Info<< " (forcing " << resolvedForcing << ")";
}
Info<< ", freeSurface " << freeSurface << ", epsMin " << epsMin << nl << endl;

if (couplingMode == "static")
{
    for (const word name : {"alphaSolid", "Us", "Ksl"})
    {
        IOobject header(name, runTime.timeName(), mesh, IOobject::MUST_READ);
        if (!header.typeHeaderOk<regIOobject>(false))
        {
            FatalErrorInFunction
                << "mode static needs the field " << name << " in the start time folder "
                << runTime.timePath() << exit(FatalError);
        }
    }
}

const IOobject::writeOption couplingWrite = coupled ? IOobject::AUTO_WRITE : IOobject::NO_WRITE;

volScalarField alphaSolid
(
    IOobject
    (
        "alphaSolid", runTime.timeName(), mesh, IOobject::READ_IF_PRESENT, couplingWrite
    ),
    mesh,
    dimensionedScalar(dimless, Zero),
    zeroGradientFvPatchScalarField::typeName
);

volVectorField Us
(
    IOobject("Us", runTime.timeName(), mesh, IOobject::READ_IF_PRESENT, couplingWrite),
    mesh,
    dimensionedVector(dimVelocity, Zero),
    zeroGradientFvPatchVectorField::typeName
);

volScalarField Ksl
(
    IOobject("Ksl", runTime.timeName(), mesh, IOobject::READ_IF_PRESENT, couplingWrite),
    mesh,
    dimensionedScalar(dimDensity/dimTime, Zero),
    zeroGradientFvPatchScalarField::typeName
);

// Fluid volume fraction eps = max(1 - alphaSolid, epsMin); 1 in resolved mode
volScalarField alphac
(
    IOobject("alphac", runTime.timeName(), mesh, IOobject::NO_READ, couplingWrite),
    mesh,
    dimensionedScalar("one", dimless, 1.0),
    zeroGradientFvPatchScalarField::typeName
);
if (coupled && !resolved)
{
    alphac = max(1.0 - alphaSolid, epsMin);
    alphac.correctBoundaryConditions();
}
alphac.oldTime();

surfaceScalarField alphacf("alphacf", fvc::interpolate(alphac));
surfaceScalarField alphaRhoPhic("alphaRhoPhic", alphacf*rhoPhi);
volScalarField alphacRho("alphacRho", alphac*rho);
alphacRho.oldTime();

volVectorField forceDensity
(
    IOobject
    (
        "forceDensity",
        runTime.timeName(),
        mesh,
        IOobject::NO_READ,
        resolved ? IOobject::AUTO_WRITE : IOobject::NO_WRITE
    ),
    mesh,
    dimensionedVector(dimPressure/dimLength, Zero),
    zeroGradientFvPatchVectorField::typeName
);

// Resolved mode, direct forcing of the fluid towards Us: the coefficient K_df, N s/m^4
// (kg m^-3 s^-1), and K_df/alphaSolid, the force on the solid per unit solid volume and
// unit slip (updateSolidForcing.H)
volScalarField Kdf
(
    IOobject("Kdf", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::NO_WRITE),
    mesh,
    dimensionedScalar(dimDensity/dimTime, Zero),
    zeroGradientFvPatchScalarField::typeName
);
volScalarField KdfPerSolid
(
    IOobject("KdfPerSolid", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::NO_WRITE),
    mesh,
    dimensionedScalar(dimDensity/dimTime, Zero),
    zeroGradientFvPatchScalarField::typeName
);

// Force of the fluid on the solid per unit solid volume through the direct forcing,
// K_df (U - Us)/alphaSolid [N/m^3]; in mode exchange the mean over the last macro step
// (read back on a restart; zero at a fresh start)
volVectorField solidForcing
(
    IOobject
    (
        "solidForcing",
        runTime.timeName(),
        mesh,
        resolved ? IOobject::READ_IF_PRESENT : IOobject::NO_READ,
        resolved ? IOobject::AUTO_WRITE : IOobject::NO_WRITE
    ),
    mesh,
    dimensionedVector(dimPressure/dimLength, Zero),
    zeroGradientFvPatchVectorField::typeName
);
vectorField solidForcingSum(mesh.nCells(), Zero);
scalar solidForcingTime = 0;

if (!freeSurface)
{
    alpha1 = 1.0;
    alpha1.correctBoundaryConditions();
    alpha2 = 0.0;
    alpha2.correctBoundaryConditions();
    rho == alpha1*rho1 + alpha2*rho2;
    rhoPhi = phi*rho1;
}
