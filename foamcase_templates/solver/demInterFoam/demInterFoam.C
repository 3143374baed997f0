/*---------------------------------------------------------------------------*\
    gravelfoam: demInterFoam

Description
    VOF solver for water and air (MULES alpha, PIMPLE, p_rgh; static mesh)
    coupled to a DEM through files.  constant/couplingProperties selects:

      mode none      plain VOF, eps = 1, no exchange: the interFoam equations;
      mode static    alphaSolid, Us, Ksl read once from the start time folder
                     (porous blocks, validation);
      mode exchange  long-lived process meeting the DEM every macro step in
                     exchangeDir (protocol: docs/exchange_protocol.md).

    Coupled modes use the fluid fraction eps = max(1 - alphaSolid, epsMin) in
    continuity (in exchange mode alphaSolid is interpolated linearly in time over
    the macro step, from its value at the start to the one the DEM sent for the end), ddt(eps) + div(eps phi) = 0, and momentum (CFDEM model A, in
    the flux form of MPPICInterFoam: pressure, buoyancy and surface tension
    act on eps), with the semi-implicit exchange -K U + K Us whose explicit
    part enters through face fluxes (no checkerboarding); in unresolved mode
    the faces carry the drag as the series resistance of their two half cells,
    so a bed's faces cost the drop of their half cells whatever the time step
    (faceDrag.H).  alpha.water is
    advected by the interstitial velocity (VoF MULES with the dilatation
    term alpha*div(phi)); with a uniform eps every eps cancels and the
    solution is interFoam's.  "resolved on" sets eps = 1, drives the fluid inside the
    solid to Us (direct forcing) and writes forceDensity = -grad p + div tau and
    solidForcing, the direct forcing's force on the solid per solid volume
    (resolvedForcing fraction, the default; see UEqn.H).
    "freeSurface off" skips alpha transport (single phase water).

    Exchange mode writes time folders only when the DEM asks ("write": true in
    a to_fluid header: the folder of the end of that macro step) and on "stop";
    each such folder gets uniform/demExchange (exchange step, time, deltaT and
    the step saved before the last clamp, 17 digits), so a restart from it
    (startFrom latestTime) continues the same trajectory: the step numbering,
    time and time step are restored and the initial flux correction is skipped.
    The time step is never shortened to hit controlDict write times there: the
    macro-step ends are hit exactly instead.

\*---------------------------------------------------------------------------*/

#include "fvCFD.H"
#include "CMULES.H"
#include "EulerDdtScheme.H"
#include "localEulerDdtScheme.H"
#include "CrankNicolsonDdtScheme.H"
#include "subCycle.H"
#include "immiscibleIncompressibleTwoPhaseMixture.H"
#include "turbulentTransportModel.H"
#include "pimpleControl.H"
#include "fvOptions.H"
#include "CorrectPhi.H"
#include "fvcSmooth.H"
#include "zeroGradientFvPatchFields.H"
#include "reverseLinear.H"
#include "cyclicAMIFvPatch.H"
#include "fixedFluxExtrapolatedPressureFvPatchScalarField.H"
#include "extrapolatedCalculatedFvPatchFields.H"

#include "demExchange.H"
#include "faceDrag.H"

// * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * //

int main(int argc, char *argv[])
{
    argList::addNote
    (
        "VOF solver (water/air) coupled to a DEM: fluid fraction eps in continuity"
        " and momentum, semi-implicit momentum exchange, optional resolved"
        " direct forcing; settings in constant/couplingProperties."
    );

    #include "postProcess.H"

    #include "addCheckCaseOptions.H"
    #include "setRootCaseLists.H"
    #include "createTime.H"
    #include "createMesh.H"
    #include "initContinuityErrs.H"
    #include "createControl.H"
    #include "createTimeControls.H"
    #include "createFields.H"
    #include "createAlphaFluxes.H"
    #include "couplingFields.H"

    // Exchange state (restored from uniform/demExchange on a restart)
    autoPtr<demExchange> exchange;
    label exchangeStep = 0;
    scalar macroEndTime = GREAT;
    bool stopRequested = false;
    bool writeRequested = false;
    label lastWriteIndex = -1;
    scalar deltaTBeforeClamp = -1;
    bool exchangeRestart = false;

    // alphaSolid at the start of the current macro step. The DEM sends the bodies'
    // alphaSolid at the END of the macro step; eps is interpolated linearly in time
    // between the two, so the eps change of a macro step enters continuity spread
    // over its fluid steps (as ddt(eps) at the mean rate) instead of all of it in
    // the first fluid step (m times the rate, a pressure spike every macro step)
    scalar macroStartTime = runTime.value();
    volScalarField alphaSolidStart
    (
        IOobject
        (
            "alphaSolidStart", runTime.timeName(), mesh, IOobject::NO_READ, IOobject::NO_WRITE
        ),
        alphaSolid
    );

    if (exchangeMode)
    {
        #include "readExchangeState.H"
    }

    if (LTS)
    {
        FatalErrorInFunction
            << "local time stepping (LTS) is not supported by demInterFoam" << exit(FatalError);
    }

    // Initial flux correction, as a VOF solver on a static mesh does; not on the
    // restart of a coupled run, whose flux is the one it stopped with
    if (!exchangeRestart)
    {
        CorrectPhi
        (
            U,
            phi,
            p_rgh,
            dimensionedScalar("rAUf", dimTime/rho.dimensions(), 1),
            geometricZeroField(),
            pimple
        );

        #include "continuityErrs.H"
    }

    turbulence->validate();

    #include "CourantNo.H"
    #include "setInitialDeltaT.H"

    if (exchangeMode)
    {
        exchange.reset(new demExchange(exchangeDir, exchangeTimeout, mesh.nCells()));
        Info<< "Exchange folder " << exchangeDir << ", timeout " << exchangeTimeout
            << " s" << nl << endl;
        #include "writeToDem.H"
        #include "readFromDem.H"
    }

    // * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * //

    Info<< "\nStarting time loop\n" << endl;

    while (exchangeMode ? !stopRequested : runTime.run())
    {
        #include "readTimeControls.H"

        if (deltaTBeforeClamp > 0)
        {
            runTime.setDeltaT(deltaTBeforeClamp, false);
            deltaTBeforeClamp = -1;
        }

        #include "CourantNo.H"
        #include "alphaCourantNo.H"
        if (exchangeMode)
        {
            #include "setDeltaTExchange.H"
        }
        else
        {
            #include "setDeltaT.H"
        }

        if (exchangeMode)
        {
            // Land exactly on the end of the macro step in equal steps: the steps left are
            // the time left over deltaT, rounded up unless within 1 % above a whole number
            // (as Time::adjustDeltaT does for write times). Shortening only a step longer
            // than the time left made slivers: runTime.value() is a running sum of deltaT
            // and falls behind the DEM's end times (n + 1) dt_macro by round-off (5.5e-13 s
            // after 9985 steps of 5e-4 s); once that passed the end tolerance below, an
            // extra step of 5.5e-13 s was taken, whose pressure (1/deltaT terms) reached
            // 1e11 Pa/m with U unchanged, and -V grad p gave a 40 mm sphere 7e6 N.
            const scalar remaining = macroEndTime - runTime.value();
            const scalar nSteps = remaining/runTime.deltaTValue();
            if (remaining > 0 && nSteps < 1e9)
            {
                const label nLeft = max(label(nSteps + 0.99), label(1));
                const scalar deltaTEven = remaining/nLeft;
                if (deltaTEven != runTime.deltaTValue())
                {
                    deltaTBeforeClamp = runTime.deltaTValue();
                    runTime.setDeltaT(deltaTEven, false);
                }
            }
        }

        ++runTime;

        Info<< "Time = " << runTime.timeName() << nl << endl;

        if (coupled)
        {
            if (!resolved)
            {
                if (exchangeMode)
                {
                    const scalar span = macroEndTime - macroStartTime;
                    const scalar w =
                        span > 0
                      ? min(max((runTime.value() - macroStartTime)/span, 0.0), 1.0)
                      : 1.0;
                    alphac = max(1.0 - ((1.0 - w)*alphaSolidStart + w*alphaSolid), epsMin);
                }
                else
                {
                    alphac = max(1.0 - alphaSolid, epsMin);
                }
                alphac.correctBoundaryConditions();
            }
            alphacf = fvc::interpolate(alphac);
        }

        // --- Pressure-velocity PIMPLE corrector loop
        while (pimple.loop())
        {
            #include "alphaControls.H"

            if (freeSurface)
            {
                if (coupled)
                {
                    // VoF alpha equation with the dilatation of the interstitial flux
                    #define DEM_COUPLED_ALPHA
                    #include "alphaEqnSubCycle.H"
                    #undef DEM_COUPLED_ALPHA
                }
                else
                {
                    #include "alphaEqnSubCycle.H"
                }
            }
            else
            {
                rhoPhi = phi*rho1;
            }

            mixture.correct();

            if (coupled)
            {
                // eps-weighted mass flux and density of the momentum equation
                alphaRhoPhic = alphacf*rhoPhi;
                alphacRho = alphac*rho;
            }

            #include "UEqn.H"

            // --- Pressure corrector loop
            while (pimple.correct())
            {
                #include "pEqn.H"
            }

            if (pimple.turbCorr())
            {
                turbulence->correct();
            }
        }

        if (resolved)
        {
            #include "updateSolidForcing.H"
        }

        if (exchangeMode)
        {
            const scalar tol = 1e-9*runTime.deltaTValue() + 1e-14*mag(macroEndTime);
            if (runTime.value() >= macroEndTime - tol)
            {
                ++exchangeStep;
                if (writeRequested)
                {
                    // the time folder first: once the DEM sees this step's message,
                    // the folder of its time is complete
                    #include "writeExchangeTime.H"
                }
                #include "writeToDem.H"
                #include "readFromDem.H"
            }
        }
        else
        {
            if (resolved && runTime.writeTime())
            {
                #include "updateForceDensity.H"
            }
            runTime.write();
        }

        runTime.printExecutionTime(Info);
    }

    if (exchangeMode)
    {
        Info<< "Exchange: stop received at step " << exchangeStep
            << ", writing time " << runTime.timeName() << nl << endl;
        #include "writeExchangeTime.H"
    }

    Info<< "End\n" << endl;

    return 0;
}


// ************************************************************************* //
