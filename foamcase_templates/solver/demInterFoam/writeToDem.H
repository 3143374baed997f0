// demInterFoam: send the fluid fields of macro step exchangeStep to the DEM
{
    if (resolved)
    {
        #include "updateForceDensity.H"
    }
    const volVectorField gradp("gradp", fvc::grad(p));
    HashTable<const scalarField*> scalars;
    HashTable<const vectorField*> vectors;
    scalars.insert("p", &p.primitiveField());
    scalars.insert("alpha.water", &alpha1.primitiveField());
    vectors.insert("U", &U.primitiveField());
    vectors.insert("gradp", &gradp.primitiveField());
    wordList order({"U", "p", "gradp", "alpha.water"});
    if (resolved)
    {
        vectors.insert("forceDensity", &forceDensity.primitiveField());
        order.append("forceDensity");
    }
    exchange->write(exchangeStep, runTime.value(), scalars, vectors, order);
}
